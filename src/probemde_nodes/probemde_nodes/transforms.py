"""/tf_static and /tf from the raw /robot_description and joint-state bytes a node received (the recorder and the
live view both place the arms in 3D this way; probemde_core.wire.bag.tf builds the messages), and on DDS where
tf2_msgs is installed (the arm driver)."""
from __future__ import annotations

from typing import Callable

from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from probemde_core.wire.bag.tf import TF_STATIC_TOPIC, TF_TOPIC, TransformStream
from probemde_core.wire.contract import TOPICS

from .conversions import stamp_ns
from .node_util import LATCHED_QOS, STREAM_QOS


def transforms_for(stream: TransformStream, topic: str, data: bytes, now_ns: int) -> list[tuple[str, bytes]]:
    """(tf topic, TFMessage CDR) to send after a message of ``topic``; ProbeMDEError on a bad description."""
    if topic == TOPICS["robot_description"]:
        return stream.description(deserialize_message(data, String).data, now_ns)
    if topic == TOPICS["joint_states"]:
        js = deserialize_message(data, JointState)
        return stream.joint_state(list(js.name), list(js.position), stamp_ns(js.header.stamp) or now_ns)
    return []


def tf_qos(tf_topic: str):
    """The QoS rosbag2 would record for tf_static (latched) and tf (a stream)."""
    return LATCHED_QOS if tf_topic == TF_STATIC_TOPIC else STREAM_QOS


def dds_tf_publisher(node: Node) -> Callable[[list[tuple[str, bytes]]], None] | None:
    """Where tf2_msgs is installed (a full ROS install; it has no Python wheel), a function that publishes
    transforms_for-style (tf topic, TFMessage CDR) pairs on DDS /tf and /tf_static, as robot_state_publisher
    would; None without tf2_msgs (the bag and the live view still get them)."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    pubs = {t: node.create_publisher(TFMessage, t, tf_qos(t)) for t in (TF_TOPIC, TF_STATIC_TOPIC)}

    def publish(transforms: list[tuple[str, bytes]]) -> None:
        for tf_topic, data in transforms:
            pubs[tf_topic].publish(data)          # CDR bytes: rclpy publishes them as they are

    return publish
