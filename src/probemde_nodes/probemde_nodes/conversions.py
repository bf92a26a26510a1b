"""Message <-> numpy conversion for the common_interfaces types ProbeMDE speaks (no cv_bridge needed).

Reading (``*_to_numpy``, from probemde_core.wire.messages) checks the message and raises ValueError naming
what is wrong, so a node can log a warning and keep running when another stack sends something malformed.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import Header

from probemde_core.camera import PinholeCamera
from probemde_core.camera_calibration import CameraCalibration, decode_compressed, encode_compressed
from probemde_core.wire.contract import HARDWARE_ID, StatusRecord, encode_status, status_name
from probemde_core.wire.messages import (ENCODINGS, calibration_from_info, camera_from_info, cloud_to_numpy,
                                         image_to_numpy, stamp_ns, status_records, status_values)

__all__ = ["FRAME_ID", "header", "stamp_ns", "numpy_to_image", "image_to_numpy", "camera_info", "camera_from_info",
           "calibration_info", "calibration_from_info", "numpy_to_compressed", "compressed_to_numpy", "numpy_to_cloud",
           "cloud_to_numpy", "pose_stamped", "pose_orientation", "pose_to_numpy", "status_array", "status_message",
           "status_values", "status_records"]

FRAME_ID = "camera_optical"


def header(stamp: Time, frame_id: str = FRAME_ID) -> Header:
    return Header(stamp=stamp, frame_id=frame_id)


def numpy_to_image(array: np.ndarray, encoding: str, hdr: Header) -> Image:
    """rgb8 (H, W, 3) uint8 or 32FC1 (H, W) float32 array -> sensor_msgs/Image."""
    dtype, channels = ENCODINGS[encoding]
    a = np.ascontiguousarray(array, dtype=dtype)
    h, w = a.shape[:2]
    msg = Image(header=hdr, height=h, width=w, encoding=encoding, is_bigendian=0,
                step=w * channels * np.dtype(dtype).itemsize)
    msg.data = a.tobytes()
    return msg


def camera_info(camera: PinholeCamera, hdr: Header) -> CameraInfo:
    """CameraInfo of an undistorted pinhole camera (plumb_bob with zero distortion)."""
    k = [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0]
    p = [camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return CameraInfo(header=hdr, width=camera.width, height=camera.height, distortion_model="plumb_bob",
                      d=[0.0] * 5, k=k, r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], p=p)


def calibration_info(calibration: CameraCalibration, hdr: Header) -> CameraInfo:
    """CameraInfo of a calibration as it is (distortion included), as camera_info_manager publishes it."""
    return CameraInfo(header=hdr, width=calibration.width, height=calibration.height,
                      distortion_model=calibration.distortion_model, d=list(calibration.d), k=list(calibration.k),
                      r=list(calibration.r), p=list(calibration.p))


def numpy_to_compressed(rgb: np.ndarray, codec: str, hdr: Header, jpeg_quality: int = 90) -> CompressedImage:
    """(H, W, 3) uint8 RGB -> sensor_msgs/CompressedImage ('jpeg' or 'png'), as image_transport's plugin sends it."""
    fmt, data = encode_compressed(rgb, codec, jpeg_quality)
    msg = CompressedImage(header=hdr, format=fmt)
    msg.data = data
    return msg


def compressed_to_numpy(msg: CompressedImage) -> np.ndarray:
    """sensor_msgs/CompressedImage -> (H, W, 3) uint8 RGB; ValueError (CalibrationError) on undecodable data."""
    return decode_compressed(bytes(msg.data), msg.format)


def numpy_to_cloud(columns: dict[str, np.ndarray], hdr: Header) -> PointCloud2:
    """Unorganised float32 PointCloud2 whose fields are the given columns (all of length N)."""
    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    data = np.stack([np.asarray(columns[k], dtype=np.float32).reshape(n) for k in names], axis=1) if n else \
        np.zeros((0, len(names)), np.float32)
    fields = [PointField(name=k, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, k in enumerate(names)]
    msg = PointCloud2(header=hdr, height=1, width=n, fields=fields, is_bigendian=False,
                      point_step=4 * len(names), row_step=4 * len(names) * n, is_dense=True)
    msg.data = np.ascontiguousarray(data).tobytes()
    return msg


def _status(stamp: Time, name: str, phase: str, values: dict, level: int) -> DiagnosticArray:
    status = DiagnosticStatus(level=bytes([level]), name=name, message=phase, hardware_id=HARDWARE_ID,
                              values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])
    return DiagnosticArray(header=header(stamp, ""), status=[status])


def status_message(stamp: Time, record: StatusRecord, level: int = 0) -> DiagnosticArray:
    """A DiagnosticArray with one node's status record, encoded as the contract says."""
    return _status(stamp, *encode_status(record), level)


def status_array(stamp: Time, node: str, phase: str, values: dict, level: int = 0) -> DiagnosticArray:
    """A DiagnosticArray with one status 'probemde/<node>' whose message is the phase (untyped values)."""
    return _status(stamp, status_name(node), phase, values, level)


def pose_stamped(position_m: np.ndarray, frame_id: str, stamp: Time,
                 orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> PoseStamped:
    """geometry_msgs/PoseStamped of a position (3,) [m] in ``frame_id`` (a CRTK setpoint or measured_cp)."""
    msg = PoseStamped(header=header(stamp, frame_id))
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position_m)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in orientation_xyzw)
    return msg


def pose_orientation(msg: PoseStamped) -> tuple[float, float, float, float]:
    """The orientation [qx, qy, qz, qw] of a PoseStamped."""
    o = msg.pose.orientation
    return (o.x, o.y, o.z, o.w)


def pose_to_numpy(msg: PoseStamped) -> np.ndarray:
    """The position (3,) [m] of a PoseStamped; ValueError if it is not finite."""
    p = msg.pose.position
    xyz = np.array([p.x, p.y, p.z], dtype=np.float64)
    if not np.isfinite(xyz).all():
        raise ValueError(f"pose position {xyz.tolist()} is not finite")
    return xyz
