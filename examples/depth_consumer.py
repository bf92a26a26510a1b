#!/usr/bin/env python3
"""Another stack's view of ProbeMDE: subscribe to /probemde/depth (32FC1, metres, REP 118) with plain rclpy and
common_interfaces only -- no ProbeMDE import -- and print each frame's depth range.

    python examples/depth_consumer.py [--count N]
"""
import argparse
import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import Image


class DepthConsumer(Node):
    def __init__(self, count: int) -> None:
        super().__init__("depth_consumer")
        self.left = count
        self.create_subscription(Image, "/probemde/depth", self.on_depth, 10)   # default QoS matches

    def on_depth(self, msg: Image) -> None:
        if msg.encoding != "32FC1":
            self.get_logger().warning(f"unexpected encoding {msg.encoding}")
            return
        depth = np.frombuffer(bytes(msg.data), np.float32).reshape(msg.height, msg.step // 4)[:, :msg.width]
        valid = depth[np.isfinite(depth)]
        print(f"depth {msg.width}x{msg.height} stamp {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d} "
              f"frame {msg.header.frame_id}: {valid.min() * 1e3:.1f}-{valid.max() * 1e3:.1f} mm", flush=True)
        self.left -= 1
        if self.left == 0:
            raise SystemExit(0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=0, help="exit after N depth images (default: run until Ctrl-C)")
    args = parser.parse_args()
    rclpy.init()
    node = DepthConsumer(args.count)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as done:
        return int(done.code or 0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
