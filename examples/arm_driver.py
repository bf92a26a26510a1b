#!/usr/bin/env python3
"""Bring your own arm: answer /probemde/probe_targets with /probemde/measurements, as `probemde session
--no-sim-arm` expects. Each target is a pixel (u, v) and a unit ray (x, y, z) in camera_optical; the answer is
the cloud of ALL contacts so far (x, y, z in metres, u, v), stamped like the targets it answers.

Replace ``touch`` with your robot: move the probe along the ray until contact and return the contact point. Here the
"robot" reads the simulator's ground-truth depth (/sim/depth_ground_truth) where the ray meets the image, so the
example runs anywhere.

    python examples/arm_driver.py
"""
import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from probemde_nodes.conversions import cloud_to_numpy, image_to_numpy, numpy_to_cloud
from probemde_nodes.node_util import CAMERA_READER_QOS, COMMAND_QOS, EVENT_QOS, STREAM_QOS


class MyArmDriver(Node):
    def __init__(self) -> None:
        super().__init__("my_arm_driver")
        self.contacts: list[list[float]] = []       # x, y, z, u, v of every contact so far
        self.depth = None
        self.k = None                               # camera intrinsics (3x3)
        self.waiting = None                         # targets that came before the camera and depth
        self.pub = self.create_publisher(PointCloud2, "/probemde/measurements", EVENT_QOS)
        self.create_subscription(Image, "/sim/depth_ground_truth", self.on_depth, STREAM_QOS)
        # best-effort: matches sensor-data camera drivers (most of them, and examples/camera_publisher.py) too
        self.create_subscription(CameraInfo, "/camera/camera_info", self.on_info, CAMERA_READER_QOS)
        self.create_subscription(PointCloud2, "/probemde/probe_targets", self.on_targets, COMMAND_QOS)

    def on_depth(self, msg: Image) -> None:
        self.depth = image_to_numpy(msg, "32FC1")
        self.answer_waiting()

    def on_info(self, msg: CameraInfo) -> None:
        self.k = np.array(msg.k, np.float64).reshape(3, 3)
        self.answer_waiting()

    def answer_waiting(self) -> None:
        if self.waiting is not None and self.depth is not None and self.k is not None:
            msg, self.waiting = self.waiting, None
            self.on_targets(msg)

    def touch(self, ray: np.ndarray):
        """The contact point (m, camera_optical) on ``ray``, or None if the probe felt nothing."""
        u, v, _ = self.k @ (ray / ray[2])
        h, w = self.depth.shape
        col, row = int(round(u)), int(round(v))
        if not (0 <= col < w and 0 <= row < h) or not np.isfinite(self.depth[row, col]):
            return None
        return ray * float(self.depth[row, col]) / ray[2]

    def on_targets(self, msg: PointCloud2) -> None:
        if self.depth is None or self.k is None:
            self.waiting = msg
            return
        t = cloud_to_numpy(msg, ("u", "v", "x", "y", "z"))
        for u, v, x, y, z in zip(t["u"], t["v"], t["x"], t["y"], t["z"]):
            point = self.touch(np.array([x, y, z], np.float64))
            if point is not None:                   # a probe that felt nothing is left out
                self.contacts.append([*point, float(u), float(v)])
        c = np.array(self.contacts, np.float64).reshape(-1, 5)
        self.pub.publish(numpy_to_cloud({"x": c[:, 0], "y": c[:, 1], "z": c[:, 2], "u": c[:, 3], "v": c[:, 4]},
                                        msg.header))   # same stamp as the targets: the batch is answered
        self.get_logger().info(f"answered {len(t['u'])} targets, {len(self.contacts)} contacts so far")


def main() -> int:
    rclpy.init()
    node = MyArmDriver()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
