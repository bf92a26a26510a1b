"""Reading ROS message contents into numpy without ROS: works on rclpy messages and on the dataclasses
a bag decoder (rosbags) returns alike, since both carry the same field names.

Each function checks the message and raises ValueError naming what is wrong; ``status_records`` hands a
status that breaks the contract (probemde_core.wire.contract) to a callback instead, so one bad status drops alone.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..camera import PinholeCamera
from ..camera_calibration import CalibrationError, CameraCalibration
from ..validation import shown
from .contract import STATUS_RECORDS, StatusError, StatusRecord, decode_status

FLOAT32 = 7                       # sensor_msgs/PointField.FLOAT32
ENCODINGS = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "32FC1": (np.float32, 1), "mono8": (np.uint8, 1)}


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def image_to_numpy(msg: Any, expected_encoding: str | tuple[str, ...]) -> np.ndarray:
    """sensor_msgs/Image -> array (rgb8/bgr8 -> (H, W, 3) uint8 RGB; 32FC1 -> (H, W) float32)."""
    allowed = (expected_encoding,) if isinstance(expected_encoding, str) else expected_encoding
    if msg.encoding not in allowed:
        raise ValueError(f"image encoding '{msg.encoding}' is not {' or '.join(allowed)}")
    dtype, channels = ENCODINGS[msg.encoding]
    row = msg.width * channels * np.dtype(dtype).itemsize
    data = bytes(msg.data)
    if msg.width == 0 or msg.height == 0 or msg.step < row or len(data) != msg.step * msg.height:
        raise ValueError(f"image of {msg.width}x{msg.height} with step {msg.step} has {len(data)} bytes")
    if msg.is_bigendian and np.dtype(dtype).itemsize > 1:
        raise ValueError("big-endian images are not supported")
    raw = np.frombuffer(data, dtype=np.uint8).reshape(msg.height, msg.step)[:, :row]
    a = raw.copy().view(dtype).reshape(msg.height, msg.width, channels)
    if msg.encoding == "bgr8":
        a = a[..., ::-1].copy()
    return a[..., 0] if channels == 1 else a


def camera_from_info(msg: Any) -> PinholeCamera:
    """The pinhole camera of a sensor_msgs/CameraInfo; ValueError naming the field for a size, focal length or
    principal point that no camera has (zero, negative, NaN, infinite or implausible: PinholeCamera's checks), and
    for non-zero distortion: such a camera is no pinhole (``calibration_from_info`` reads it for undistortion)."""
    k = list(msg.k)
    if len(k) != 9:
        raise ValueError(f"camera info k has {len(k)} entries, not 9")
    d = list(getattr(msg, "d", ()))
    if any(x != 0.0 for x in d):
        raise ValueError(f"camera info has {shown(getattr(msg, 'distortion_model', ''))} distortion d = {shown(d, 60)}: no pinhole "
                         f"camera (its images must be undistorted first, as the MDE server does)")
    try:
        return PinholeCamera(int(msg.width), int(msg.height), float(k[0]), float(k[4]), float(k[2]), float(k[5]))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"camera info: {exc}") from None


def calibration_from_info(msg: Any) -> CameraCalibration:
    """The calibration of a sensor_msgs/CameraInfo, distortion included (its ``undistorted`` camera is the pinhole
    camera its images are undistorted onto); CalibrationError (a ValueError) naming the field that is wrong."""
    r, p = tuple(msg.r), tuple(msg.p)         # all zero: not given (a CameraInfo's defaults)
    optional = {**({"r": r} if any(r) else {}), **({"p": p} if any(p) else {})}
    try:
        return CameraCalibration(int(msg.width), int(msg.height), tuple(msg.k),
                                 str(msg.distortion_model or "plumb_bob"), tuple(msg.d), **optional)
    except CalibrationError as exc:
        raise CalibrationError(f"camera info: {str(exc).removeprefix('calibration ')}") from None


def cloud_to_numpy(msg: Any, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Columns of a float32 PointCloud2 (any field order); ValueError if a required field is missing."""
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in required if k not in fields]
    if missing:
        raise ValueError(f"point cloud lacks field(s) {', '.join(missing)}")
    n = msg.width * msg.height
    data = bytes(msg.data)
    if len(data) != msg.point_step * n:
        raise ValueError(f"point cloud of {n} points with point_step {msg.point_step} has {len(data)} bytes")
    raw = np.frombuffer(data, dtype=np.uint8).reshape(n, msg.point_step)
    out = {}
    for k in required:
        f = fields[k]
        if f.datatype != FLOAT32 or f.offset + 4 > msg.point_step:
            raise ValueError(f"point cloud field '{k}' must be FLOAT32 inside the point")
        out[k] = raw[:, f.offset:f.offset + 4].copy().view(np.float32).reshape(n)
    return out


def status_values(msg: Any) -> list[tuple[str, str, dict[str, str]]]:
    """(name, phase, values) of each status in a diagnostic_msgs/DiagnosticArray."""
    return [(s.name, s.message, {kv.key: kv.value for kv in s.values}) for s in msg.status]


def status_records(msg: Any, on_error: Callable[[StatusError], None]) -> list[StatusRecord]:
    """The ProbeMDE node statuses of a DiagnosticArray as contract records. Statuses of other names are
    skipped; one that breaks the contract is passed to ``on_error`` (e.g. to log a warning) and dropped."""
    records = []
    for name, phase, values in status_values(msg):
        if name not in STATUS_RECORDS:
            continue
        try:
            records.append(decode_status(name, phase, values))
        except StatusError as exc:
            on_error(exc)
    return records
