"""Pinhole endoscope camera in the ``camera_optical`` frame (REP 103: z forward, x right, y down).

Pixel (u, v) = (column, row) with the origin at the centre of the top-left pixel, so the
principal point of a centred camera is ((W - 1) / 2, (H - 1) / 2).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .validation import MAX_IMAGE_SIDE, check_float, check_int

#: the simulated endoscope's horizontal field of view [deg] (scenes, datasets, the camera node)
DEFAULT_FOV_DEG = 85.0
#: plausible focal lengths, as multiples of the image side: 1e-3 is a field of view of 179.9 degrees, 1e3 one of
#: 0.06 degrees; a value outside is a unit mistake or garbage (e.g. fx = 1e-300 from a broken driver)
FOCAL_RANGE = (1e-3, 1e3)


def rescale_uv(uv: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of an image of ``from_size`` (W, H) on a ``to_size`` grid of the same view
    (pixel centres aligned, as ``PinholeCamera.scaled``); a copy, unchanged when the sizes agree."""
    uv = np.array(uv, dtype=np.float64).reshape(-1, 2)
    if tuple(from_size) != tuple(to_size) and len(uv):
        uv[:, 0] = (uv[:, 0] + 0.5) * to_size[0] / from_size[0] - 0.5
        uv[:, 1] = (uv[:, 1] + 0.5) * to_size[1] / from_size[1] - 0.5
    return uv


def nearest_pixel(uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the pixels nearest to continuous (u, v), clipped into a width x height image."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    cols = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, width - 1)
    rows = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, height - 1)
    return rows, cols


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an undistorted pinhole camera; focal lengths and principal point in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        """ValueError naming the field for a size, focal length or principal point no camera has: sides of 1 ..
        MAX_IMAGE_SIDE pixels, focal lengths within FOCAL_RANGE of the side, the principal point finite and
        within one image side of the image."""
        check_int(self.width, "camera width", 1, MAX_IMAGE_SIDE)
        check_int(self.height, "camera height", 1, MAX_IMAGE_SIDE)
        for name, value, side in (("fx", self.fx, self.width), ("fy", self.fy, self.height)):
            check_float(value, f"camera {name}", FOCAL_RANGE[0] * side, FOCAL_RANGE[1] * side, unit="px")
        for name, value, side in (("cx", self.cx, self.width), ("cy", self.cy, self.height)):
            check_float(value, f"camera {name}", -float(side), 2.0 * side, unit="px")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float = 85.0) -> "PinholeCamera":
        """Square-pixel camera whose horizontal field of view is ``fov_deg`` degrees."""
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        if not 1.0 < fov_deg < 179.0:    # NaN too
            raise ValueError(f"field of view must be in (1, 179) degrees, got {fov_deg}")
        f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    def scaled(self, width: int, height: int) -> "PinholeCamera":
        """The same optics resampled to another image size (e.g. the ensemble's resolution)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(
            width, height, self.fx * sx, self.fy * sy,
            (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
        )

    @property
    def k_matrix(self) -> np.ndarray:
        """3x3 intrinsic matrix K, as in sensor_msgs/CameraInfo.k."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PinholeCamera":
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                   float(d["cx"]), float(d["cy"]))

    def rays(self, pixels_uv: np.ndarray) -> np.ndarray:
        """Unit direction vectors (N, 3) in camera_optical through pixels (N, 2) of (u, v)."""
        uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
        d = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy,
                      np.ones(len(uv))], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def back_project(self, pixels_uv: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """3-D points (N, 3) in camera_optical at depth z = ``depth_m`` through pixels (N, 2)."""
        uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
        z = np.asarray(depth_m, dtype=np.float64).reshape(-1)
        return np.stack([(uv[:, 0] - self.cx) / self.fx * z, (uv[:, 1] - self.cy) / self.fy * z, z], axis=1)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of (u, v) and depths z (N,) of points (N, 3) in camera_optical."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)
        return uv, z

    def contains(self, pixels_uv: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask of pixels whose nearest pixel centre lies inside the image."""
        uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
        r = np.rint(uv)
        return (r[:, 0] >= 0) & (r[:, 0] < self.width) & (r[:, 1] >= 0) & (r[:, 1] < self.height)
