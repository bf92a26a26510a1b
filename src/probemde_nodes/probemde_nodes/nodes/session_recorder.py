"""Session recorder: writes every topic of the session, as the serialized bytes DDS delivered, to a
rosbag2-compatible MCAP bag, finalised on Ctrl-C / shutdown so the file is always complete."""
from __future__ import annotations

import sys

from rclpy.node import Node

from probemde_core.bag import BagWriter
from probemde_core.contract import SESSION_RECORDER, TOPIC_TYPES

from ..node_util import declare, message_class, recording_qos, run_node, topic_qos


class SessionRecorder(Node):
    def __init__(self) -> None:
        super().__init__(SESSION_RECORDER)
        path = declare(self, "bag", "session_bag", "bag directory to write (must not exist yet)")
        topics = declare(self, "topics", [""], "topics to record (empty = every ProbeMDE topic)")
        chosen = [t for t in topics if t] or list(TOPIC_TYPES)
        unknown = [t for t in chosen if t not in TOPIC_TYPES]
        if unknown:
            raise ValueError(f"cannot record unknown topic(s) {', '.join(unknown)}")
        self.writer = BagWriter(path)
        self.count = 0
        for topic in chosen:
            type_name, qos = TOPIC_TYPES[topic], topic_qos(topic)
            self.create_subscription(message_class(type_name), topic,
                                     lambda data, t=topic, n=type_name, q=qos: self.record(t, n, q, data), recording_qos(qos),
                                     raw=True)
        self.get_logger().info(f"recording {len(chosen)} topics to {path}")

    def record(self, topic: str, type_name: str, qos, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        self.writer.add_message(topic, type_name, data, now, now, qos=qos)
        self.count += 1

    def destroy_node(self) -> None:
        self.writer.close()
        print(f"[{SESSION_RECORDER}] bag closed with {self.count} messages", file=sys.stderr, flush=True)
        super().destroy_node()


def main(args=None) -> int:
    return run_node(SessionRecorder, args)


if __name__ == "__main__":
    raise SystemExit(main())
