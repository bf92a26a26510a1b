#!/usr/bin/env python3
"""Bring your own camera: publish /camera/image_raw (rgb8, frame camera_optical) and /camera/camera_info with the
same stamp, with sensor-data QoS (best-effort) as most camera drivers do. The frames come from an image file (any
format OpenCV reads) and a pinhole camera of the given horizontal field of view, or a calibration YAML
(camera_info_manager's, --camera-info); --compressed sends them as image_transport's compressed topic
(/camera/image_raw/compressed, JPEG or PNG) instead, for `probemde session --image-transport compressed`.

    python examples/camera_publisher.py IMAGE [--fov-deg 90] [--rate-hz 4] [--compressed png|jpeg]
                                              [--camera-info FILE] [--no-camera-info]
"""
import argparse
import math
import sys

import cv2
import numpy as np
import rclpy
import yaml
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image


class CameraPublisher(Node):
    def __init__(self, rgb: np.ndarray, fov_deg: float, rate_hz: float, compressed: str = "",
                 camera_info: str = "", publish_info: bool = True) -> None:
        super().__init__("my_camera")
        self.rgb = np.ascontiguousarray(rgb)
        h, w = rgb.shape[:2]
        f = w / 2 / math.tan(math.radians(fov_deg) / 2)
        self.info = CameraInfo(width=w, height=h, distortion_model="plumb_bob", d=[0.0] * 5,
                               k=[f, 0.0, (w - 1) / 2, 0.0, f, (h - 1) / 2, 0.0, 0.0, 1.0],
                               p=[f, 0.0, (w - 1) / 2, 0.0, 0.0, f, (h - 1) / 2, 0.0, 0.0, 0.0, 1.0, 0.0])
        self.info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        if camera_info:                          # a camera_info_manager calibration, as a calibrated driver sends
            c = yaml.safe_load(open(camera_info))
            self.info = CameraInfo(width=c["image_width"], height=c["image_height"],
                                   distortion_model=c.get("distortion_model", "plumb_bob"),
                                   d=[float(x) for x in c.get("distortion_coefficients", {}).get("data", [])],
                                   k=[float(x) for x in c["camera_matrix"]["data"]],
                                   r=[float(x) for x in c.get("rectification_matrix", {}).get("data", self.info.r)],
                                   p=[float(x) for x in c.get("projection_matrix", {}).get("data", self.info.p)])
        self.compressed = compressed
        if compressed:                           # image_transport's compressed plugin: BGR data, this format string
            ok, buf = cv2.imencode(".png" if compressed == "png" else ".jpg", cv2.cvtColor(self.rgb, cv2.COLOR_RGB2BGR))
            self.data, self.format = buf.tobytes(), f"rgb8; {compressed} compressed bgr8"
            self.image_pub = self.create_publisher(CompressedImage, "/camera/image_raw/compressed",
                                                   qos_profile_sensor_data)
        else:
            self.image_pub = self.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        self.info_pub = self.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data) \
            if publish_info else None
        self.create_timer(1.0 / rate_hz, self.publish)

    def publish(self) -> None:
        stamp = self.get_clock().now().to_msg()
        h, w = self.rgb.shape[:2]
        if self.compressed:
            image = CompressedImage(format=self.format, data=self.data)
        else:
            image = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=self.rgb.tobytes())
        image.header.stamp = self.info.header.stamp = stamp
        image.header.frame_id = self.info.header.frame_id = "camera_optical"
        if self.info_pub is not None:
            self.info_pub.publish(self.info)
        self.image_pub.publish(image)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("image", help="image file to stream (e.g. a frame of your endoscope)")
    parser.add_argument("--fov-deg", type=float, default=90.0, help="horizontal field of view (default 90)")
    parser.add_argument("--rate-hz", type=float, default=4.0, help="frame rate (default 4)")
    parser.add_argument("--compressed", choices=("png", "jpeg"), default="",
                        help="publish sensor_msgs/CompressedImage on /camera/image_raw/compressed instead of raw")
    parser.add_argument("--camera-info", default="", metavar="FILE",
                        help="camera_info_manager YAML to publish as /camera/camera_info (instead of --fov-deg)")
    parser.add_argument("--no-camera-info", action="store_true",
                        help="publish no camera info (the MDE server publishes its camera_info_file's)")
    args = parser.parse_args()
    bgr = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if bgr is None:
        print(f"camera_publisher: cannot read an image from '{args.image}'", file=sys.stderr)
        return 2
    rclpy.init()
    node = CameraPublisher(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), args.fov_deg, args.rate_hz, args.compressed,
                           args.camera_info, not args.no_camera_info)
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
