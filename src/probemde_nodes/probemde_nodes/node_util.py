"""What every ProbeMDE node shares: QoS profiles, declared parameters with ranges, and main()."""
from __future__ import annotations

import sys
from typing import Any, Callable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: images, depth, camera info, clouds: reliable with a small queue (reliable and best-effort readers match)
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: the MDE server's outputs: as STREAM_QOS, but a late joiner (recorder, monitor, planner) still gets the
#: last prediction; volatile subscribers of other stacks match it too
PREDICTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: scene description and session status: late joiners get the last value
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: reading status: every node publishes there, so a reader keeps many samples, not the last one only
STATUS_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: measurements and probe targets: every message matters, keep a few
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)

TOPICS = {
    "image": "/camera/image_raw", "camera_info": "/camera/camera_info", "ground_truth": "/sim/depth_ground_truth",
    "scene": "/sim/scene_description", "depth": "/probemde/depth", "depth_info": "/probemde/camera_info",
    "variance": "/probemde/variance", "gradient": "/probemde/uncertainty_gradient",
    "targets": "/probemde/probe_targets", "measurements": "/probemde/measurements",
    "joint_states": "/arm/joint_states", "capacitance": "/arm/capacitance", "status": "/probemde/status",
    "markers": "/probemde/markers",
}


#: every topic of a session: (ROS type name, QoS its publisher offers)
TOPIC_TYPES = {
    TOPICS["image"]: ("sensor_msgs/msg/Image", STREAM_QOS),
    TOPICS["camera_info"]: ("sensor_msgs/msg/CameraInfo", STREAM_QOS),
    TOPICS["ground_truth"]: ("sensor_msgs/msg/Image", STREAM_QOS),
    TOPICS["scene"]: ("std_msgs/msg/String", LATCHED_QOS),
    TOPICS["depth"]: ("sensor_msgs/msg/Image", PREDICTION_QOS),
    TOPICS["depth_info"]: ("sensor_msgs/msg/CameraInfo", PREDICTION_QOS),
    TOPICS["variance"]: ("sensor_msgs/msg/Image", PREDICTION_QOS),
    TOPICS["gradient"]: ("sensor_msgs/msg/Image", PREDICTION_QOS),
    TOPICS["targets"]: ("sensor_msgs/msg/PointCloud2", EVENT_QOS),
    TOPICS["measurements"]: ("sensor_msgs/msg/PointCloud2", EVENT_QOS),
    TOPICS["joint_states"]: ("sensor_msgs/msg/JointState", EVENT_QOS),
    TOPICS["capacitance"]: ("std_msgs/msg/Float64", EVENT_QOS),
    TOPICS["status"]: ("diagnostic_msgs/msg/DiagnosticArray", LATCHED_QOS),
    TOPICS["markers"]: ("visualization_msgs/msg/MarkerArray", EVENT_QOS),
}


def recording_qos(offered: QoSProfile) -> QoSProfile:
    """A reader QoS compatible with ``offered`` that queues deeply, so a busy recorder loses nothing."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(offered.depth, 200),
                      reliability=offered.reliability, durability=offered.durability)


def message_class(type_name: str):
    """The Python message class of 'pkg/msg/Type'."""
    pkg, _, name = type_name.split("/")
    module = __import__(f"{pkg}.msg", fromlist=[name])
    return getattr(module, name)


def declare(node: Node, name: str, default: Any, description: str,
            value_range: tuple[float, float] | None = None, read_only: bool = False) -> Any:
    """Declare a parameter with a description (and a numeric range) and return its value."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        lo, hi = value_range
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"range given for non-numeric parameter {name}")
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return node.declare_parameter(name, default, desc).value


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Spin one node until Ctrl-C or an external shutdown, then shut down cleanly (ros2/examples style)."""
    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # a node that cannot start says why in one line, for the session to report
        print(f"[{getattr(node, 'get_name', lambda: 'probemde')()}] fatal: {exc}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
