"""A live camera against the MDE server: depth rate, latency and dropped frames.

This process plays a camera driver: it publishes a rendered endoscope image (default 640x480) and its camera info
at --rate Hz with sensor-data QoS, changing one pixel per frame so every frame is new content, to an
``mde_server`` process (the shipped default ensemble) in a ROS domain of its own, and subscribes to
``/probemde/depth`` as another stack would. After the first depth arrives it measures for --seconds: depth
messages per second, latency (receive time - the image's stamp), frames the server never answered, and whether
latency grows (median of the first and the last third of the window: a growing queue shows as a rise).

    python -m bench.live_camera [--rate 30] [--size 640x480] [--seconds 20] [--output-resolution model]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=30.0, help="camera frame rate [Hz] (default: 30)")
    p.add_argument("--size", default="640x480", help="camera image WxH (default: 640x480)")
    p.add_argument("--seconds", type=float, default=20.0, help="measurement window [s] (default: 20)")
    p.add_argument("--output-resolution", default="model", help="the server's output_resolution (default: model)")
    args = p.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    os.environ["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    from probemde_core.sim.scene import render_frame
    from probemde_core.sim.airway import AirwayScene
    from probemde_nodes.conversions import camera_info, header, numpy_to_image, stamp_ns

    frame = render_frame(AirwayScene.from_seed(100000), width, height)
    log = Path(tempfile.mkdtemp()) / "mde_server.log"
    server = subprocess.Popen([sys.executable, "-m", "probemde_nodes.nodes.mde_server", "--ros-args", "-p",
                               f"output_resolution:={args.output_resolution}"],
                              stdout=open(log, "w"), stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node("live_camera_bench")
    image_pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data)
    sent: dict[int, float] = {}               # image stamp -> monotonic send time
    answers: list[tuple[int, float]] = []     # (image stamp, monotonic receive time)
    shape: list[tuple[int, int]] = []
    counter = [0]

    def publish() -> None:
        rgb = frame.rgb.copy()
        rgb[0, 0] = (counter[0] % 256, (counter[0] // 256) % 256, 7)    # new content every frame
        counter[0] += 1
        stamp = node.get_clock().now().to_msg()
        hdr = header(stamp)
        info_pub.publish(camera_info(frame.camera, hdr))
        image_pub.publish(numpy_to_image(rgb, "rgb8", hdr))
        sent[stamp_ns(stamp)] = time.monotonic()

    def on_depth(msg: Image) -> None:
        answers.append((stamp_ns(msg.header.stamp), time.monotonic()))
        shape.append((msg.width, msg.height))

    node.create_timer(1.0 / args.rate, publish)
    node.create_subscription(Image, "/probemde/depth", on_depth, 10)
    try:
        deadline = time.monotonic() + 120
        while not answers and time.monotonic() < deadline:
            if server.poll() is not None:
                print(f"mde_server exited ({server.returncode}); its log: {log}", file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.01)
        if not answers:
            print("no depth within 120 s", file=sys.stderr)
            return 1
        start = time.monotonic()
        while time.monotonic() < start + args.seconds:
            rclpy.spin_once(node, timeout_sec=0.005)
    finally:
        server.terminate()
        server.wait(timeout=30)
        node.destroy_node()
        rclpy.try_shutdown()
    end = start + args.seconds
    window = [(s, t) for s, t in answers if start <= t < end and s in sent]
    published = [s for s, t in sent.items() if start <= t < end - 1.0]   # the last second may still be answered
    answered = {s for s, _ in window}
    latency_ms = np.array([(t - sent[s]) * 1e3 for s, t in window])
    third = max(1, len(latency_ms) // 3)
    print(f"camera {width}x{height} at {args.rate:g} Hz, output_resolution {args.output_resolution} "
          f"(depth {shape[-1][0]}x{shape[-1][1]}), {args.seconds:g} s window")
    n_published = sum(start <= t < end for t in sent.values())
    print(f"camera frames published: {n_published} ({n_published / args.seconds:.1f} Hz)")
    print(f"depth messages: {len(window)} ({len(window) / args.seconds:.1f} Hz)")
    print(f"latency image -> depth: median {np.median(latency_ms):.0f} ms, p95 {np.percentile(latency_ms, 95):.0f} ms, "
          f"max {latency_ms.max():.0f} ms")
    print(f"latency median, first third {np.median(latency_ms[:third]):.0f} ms -> last third "
          f"{np.median(latency_ms[-third:]):.0f} ms")
    print(f"frames never answered: {sum(1 for s in published if s not in answered)} of {len(published)}")
    print(f"reproduce: python -m bench.live_camera --rate {args.rate:g} --size {args.size} --seconds {args.seconds:g} "
          f"--output-resolution {args.output_resolution}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
