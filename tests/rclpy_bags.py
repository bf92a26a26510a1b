"""Bags of real rclpy-serialized messages, shared by the cli and ros layers (no DDS is started).

This module imports rclpy and probemde_nodes: tests/core never imports it (see helpers.py for that layer).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import String

from probemde_core.wire.bag import BagWriter
from probemde_core.wire.contract import PHASE_PROBING, PlannerStatus
from probemde_core.evaluation.exhaustive import ProbeSet
from probemde_nodes import conversions as cv

T0 = 1_700_000_000_000_000_000


# -- the exhaustive protocol's input (tests/cli/test_cli_exhaustive.py, tests/ros/test_exhaustive_session.py) ---

def write_bag(path: Path, frame, probes: ProbeSet | None, session_res=None, skip=(), custom_measurements=False,
              compressed: str = "", calibration=None, rgb=None):
    """A bag with the camera, its info and one measurements cloud (as a lab's own stack could record); the camera's
    images ``compressed`` ('png', 'jpeg') on image_transport's topic, its info a ``calibration`` (distortion
    included), its image ``rgb`` in place of the frame's."""
    hdr = cv.header(Time(sec=1_700_000_000))
    rgb = frame.rgb if rgb is None else rgb
    with BagWriter(path) as w:
        if "image" not in skip and compressed:
            w.add_message("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                          serialize_message(cv.numpy_to_compressed(rgb, compressed, hdr)), T0)
        elif "image" not in skip:
            w.add_message("/camera/image_raw", "sensor_msgs/msg/Image",
                          serialize_message(cv.numpy_to_image(rgb, "rgb8", hdr)), T0)
        if "info" not in skip:
            info = cv.camera_info(frame.camera, hdr) if calibration is None else cv.calibration_info(calibration, hdr)
            w.add_message("/camera/camera_info", "sensor_msgs/msg/CameraInfo", serialize_message(info), T0)
        if session_res is not None:
            w.add_message("/probemde/camera_info", "sensor_msgs/msg/CameraInfo",
                          serialize_message(cv.camera_info(frame.camera.scaled(*session_res), hdr)), T0 + 1)
        if custom_measurements:
            w.add_topic("/probemde/measurements", "lab_msgs/msg/Contacts", definition="float64 x\n")
            w.add_message("/probemde/measurements", "lab_msgs/msg/Contacts",
                          b"\x00\x01\x00\x00" + struct.pack("<d", 1.0), T0 + 2)
        elif "measurements" not in skip:
            uv = probes.uv if probes is not None else np.zeros((0, 2))
            z = probes.depth_m if probes is not None else np.zeros(0)
            p = frame.camera.back_project(uv, z)
            cloud = cv.numpy_to_cloud({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "u": uv[:, 0], "v": uv[:, 1]}, hdr)
            w.add_message("/probemde/measurements", "sensor_msgs/msg/PointCloud2", serialize_message(cloud), T0 + 2)
    return path


# -- a bag to replay (tests/ros/test_replay.py, tests/cli/test_cli_replay.py) -----------------------------------

STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SPACING_NS = 200_000_000          # depth images 0.2 s apart in the recording


def _depth_image(k):
    img = Image(height=4, width=5, encoding="32FC1", step=20, is_bigendian=0)
    img.header.frame_id = "camera_optical"
    img.header.stamp.sec, img.header.stamp.nanosec = 1_700_000_000 + k, 0
    img.data = np.full((4, 5), 0.01 * (k + 1), np.float32).tobytes()
    return img


def replay_bag(tmp_path: Path):
    """A latched status, 5 depth images 0.2 s apart and a /chatter topic: (bag path, depth images, status)."""
    path = tmp_path / "session"
    depth = [_depth_image(k) for k in range(5)]
    status = DiagnosticArray(status=[DiagnosticStatus(name="probemde/session", message="done",
                                                      values=[KeyValue(key="iteration", value="5")])])
    with BagWriter(path) as w:
        w.add_message("/probemde/status", "diagnostic_msgs/msg/DiagnosticArray", serialize_message(status), T0,
                      qos=LATCHED)
        for k, img in enumerate(depth):
            t = T0 + 1000 + k * SPACING_NS
            w.add_message("/probemde/depth", "sensor_msgs/msg/Image", serialize_message(img), t, qos=STREAM)
            w.add_message("/chatter", "std_msgs/msg/String", serialize_message(String(data=str(k))), t + 1)
    return path, depth, status


# -- a session to evaluate (tests/cli/test_cli_eval.py) --------------------------------------------------------

def session_bag(path: Path, iterations: int = 6, extra_statuses=(), chunk_size: int = 1024,
                crafted: dict[str, str] | None = None) -> Path:
    """What `probemde session` records for ``iterations`` planning iterations: per iteration the server's depth,
    variance and gradient (32FC1, 8x8), the camera's ground truth and the planner's 'probing' status naming that
    prediction. ``extra_statuses`` (CDR bytes) are recorded on /probemde/status after the first iteration; the
    small ``chunk_size`` spreads the iterations over several chunks. Each topic of ``crafted`` (topic -> a type
    name for its schema) gets a std_msgs/String per iteration under that name."""
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.02, 0.08, (8, 8)).astype(np.float32)
    with BagWriter(path, chunk_size=chunk_size) as w:
        for k in range(iterations):
            stamp = Time(sec=1_700_000_000 + k)
            t = T0 + k * 1_000_000_000
            hdr = cv.header(stamp)
            depth = (gt * rng.uniform(0.8, 1.2, gt.shape)).astype(np.float32)
            for topic, array in (("/probemde/depth", depth), ("/probemde/variance", np.full_like(gt, 1e-6)),
                                 ("/probemde/uncertainty_gradient", np.zeros_like(gt)),
                                 ("/sim/depth_ground_truth", gt)):
                image = cv.numpy_to_image(array, "32FC1", hdr)
                w.add_message(topic, "sensor_msgs/msg/Image", serialize_message(image), t)
            record = PlannerStatus(phase=PHASE_PROBING, strategy="probemde", iteration=k, planner_ms_total=1.0,
                                   budget=5 * iterations, probes=5 * k, measurements=5 * k,
                                   prediction_stamp_ns=t, u_total=6.4e-5)
            w.add_message("/probemde/status", "diagnostic_msgs/msg/DiagnosticArray",
                          serialize_message(cv.status_message(stamp, record)), t + 1, qos=LATCHED)
            for topic, type_name in (crafted or {}).items():
                w.add_topic(topic, type_name, definition="string data\n")
                w.add_message(topic, type_name, serialize_message(String(data=str(k))), t + 2)
            if k == 0:
                for j, data in enumerate(extra_statuses):
                    w.add_message("/probemde/status", "diagnostic_msgs/msg/DiagnosticArray", data, t + 2 + j,
                                  qos=LATCHED)
    return path
