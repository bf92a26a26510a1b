"""Session recorder: writes every topic of the session, as the serialized bytes DDS delivered, to a
rosbag2-compatible MCAP bag, finalised on Ctrl-C / shutdown so the file is always complete; killed (SIGKILL), it
loses at most the last ``flush_interval_s`` of messages, and `probemde bag repair` finishes the file. From
/robot_description and the joint states it also writes /tf_static and /tf (tf2_msgs has no Python wheel, so
no node can publish them over DDS), so a bag viewer places the arms in 3D."""
from __future__ import annotations

import sys

from rclpy.node import Node

from probemde_core.wire.bag import BagWriter
from probemde_core.wire.bag.tf import TF_TYPE, TransformStream
from probemde_core.wire.bag.writer import FLUSH_INTERVAL_S
from probemde_core.wire.contract import SESSION_RECORDER, TOPIC_TYPES
from probemde_core.errors import ProbeMDEError

from ..node_util import OK, Diagnostics, camera_reader_qos, declare, message_class, recording_qos, run_node, topic_qos
from ..transforms import tf_qos, transforms_for


class SessionRecorder(Node):
    def __init__(self) -> None:
        super().__init__(SESSION_RECORDER)
        path = declare(self, "bag", "session_bag", "bag directory to write (must not exist yet)")
        topics = declare(self, "topics", [""], "topics to record (empty = every ProbeMDE topic)")
        chosen = [t for t in topics if t] or list(TOPIC_TYPES)
        unknown = [t for t in chosen if t not in TOPIC_TYPES]
        if unknown:
            raise ValueError(f"cannot record unknown topic(s) {', '.join(unknown)}")
        flush_s = declare(self, "flush_interval_s", FLUSH_INTERVAL_S,
                          "seconds between writes of what was received to the bag file: what a killed recorder "
                          "(SIGKILL) may lose; shorter makes more, smaller chunks", (0.05, 60.0))
        self.writer = BagWriter(path, flush_interval_s=flush_s)
        self.count = 0
        self.transforms = TransformStream()
        for topic in chosen:
            type_name, qos = TOPIC_TYPES[topic], topic_qos(topic)
            # camera topics are read best-effort like the server reads them, so a sensor-data driver is recorded
            # two arguments: rclpy hands over the message info (the publisher's source timestamp)
            self.create_subscription(message_class(type_name), topic,
                                     lambda data, info, t=topic, n=type_name, q=qos: self.record(t, n, q, data, info),
                                     recording_qos(camera_reader_qos(topic)), raw=True)
        Diagnostics(self, lambda: (OK, f"{self.count} messages of {len(chosen)} topics recorded to {path}"))
        self.get_logger().info(f"recording {len(chosen)} topics to {path}")

    def record(self, topic: str, type_name: str, qos, data: bytes, info: dict | None = None) -> None:
        """As rosbag2 records: log time = receive time, publish time = the publisher's source timestamp; the
        offered QoS are those of the publishers discovered when the topic's first message came."""
        now = self.get_clock().now().nanoseconds
        sent = int((info or {}).get("source_timestamp") or now)
        offered = None
        if not self.writer.has_topic(topic):
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)] or qos
        self.writer.add_message(topic, type_name, data, now, sent, qos=offered)
        self.count += 1
        try:
            tf = transforms_for(self.transforms, topic, data, now)
        except ProbeMDEError as exc:
            self.get_logger().warning(f"no transforms from {topic}: {exc}", throttle_duration_sec=5.0)
            return
        for tf_topic, tf_data in tf:
            self.writer.add_message(tf_topic, TF_TYPE, tf_data, now, now, qos=tf_qos(tf_topic))
            self.count += 1

    def destroy_node(self) -> None:
        self.writer.close()
        print(f"[{SESSION_RECORDER}] bag closed with {self.count} messages", file=sys.stderr, flush=True)
        super().destroy_node()


def main(args=None) -> int:
    return run_node(SessionRecorder, args)


if __name__ == "__main__":
    raise SystemExit(main())
