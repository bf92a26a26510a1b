"""A camera's path along a scene's lumen: the start view slid along the lumen's centreline, its offset from the
centreline and its tilt carried along (turned with the centreline's direction), up to where the camera would come
closer than CAMERA_CLEARANCE_M to tissue; then back (an endoscope pushed in and drawn out). What the scene
publisher's moving camera follows (``camera_speed_m_s``); pure geometry, metres in the scene's world frame.

Sources build their path (``AirwayScene.view_path``, ``MeshScene.view_path``) from a centreline polyline with
:func:`path_along`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import SceneError

__all__ = ["ViewPath", "path_along", "PATH_STEP_M", "CAMERA_CLEARANCE_M", "SMOOTHING_M"]

#: the path's samples are this far apart along the centreline [m]
PATH_STEP_M = 2.5e-4
#: the camera keeps at least this distance from tissue along the path [m] (what the sources' placement keeps)
CAMERA_CLEARANCE_M = 1.5e-3
#: centreline points and directions are averaged over this length [m] (a voxel skeleton's steps are not smooth)
SMOOTHING_M = 4e-3


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) that turns unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-9:                                      # opposite: a half turn about any perpendicular
        p = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


@dataclass(frozen=True)
class ViewPath:
    """Camera poses along a lumen: centreline samples (N, 3) [m, world] every ``step_m`` from the one nearest the
    start camera, their unit directions (N, 3), the start pose (4x4 camera_optical -> world, m) and the length of
    the path the camera may travel [m] (clearance-limited, at most the centreline's)."""

    centre_m: np.ndarray
    tangent: np.ndarray
    start_pose: np.ndarray
    step_m: float
    length_m: float

    def pose_at_arc(self, s_m: float) -> np.ndarray:
        """The pose (4x4, m) ``s_m`` along the path from the start: the start pose moved with the centreline, its
        offset from it and its orientation turned as the centreline's direction turns."""
        u = min(max(float(s_m), 0.0), self.length_m) / self.step_m
        if u == 0.0:
            return self.start_pose.copy()                    # the start view itself, to the last bit
        i = min(int(u), len(self.centre_m) - 2)               # path_along keeps at least two samples
        f = u - i
        centre = (1.0 - f) * self.centre_m[i] + f * self.centre_m[i + 1]
        tangent = (1.0 - f) * self.tangent[i] + f * self.tangent[i + 1]
        turn = _rotation_between(self.tangent[0], tangent / np.linalg.norm(tangent))
        pose = np.eye(4)
        pose[:3, :3] = turn @ self.start_pose[:3, :3]
        pose[:3, 3] = centre + turn @ (self.start_pose[:3, 3] - self.centre_m[0])
        return pose

    def arc_at(self, distance_m: float) -> float:
        """Where along the path [m] the camera is after travelling ``distance_m`` from the start: out to the
        path's end, back to the start, out again (a triangle wave of period 2 * length_m)."""
        if self.length_m <= 0.0:
            return 0.0
        d = float(distance_m) % (2.0 * self.length_m)
        return d if d <= self.length_m else 2.0 * self.length_m - d

    def pose_at(self, distance_m: float) -> np.ndarray:
        """The camera pose (4x4 camera_optical -> world, m) after travelling ``distance_m`` along the path."""
        return self.pose_at_arc(self.arc_at(distance_m))


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Moving average of (N, k) rows over ``window`` samples, the ends averaged over what exists."""
    if window <= 1 or len(values) < 3:
        return values
    kernel = np.ones(window)
    pad = window // 2
    padded = np.pad(values, ((pad, window - 1 - pad), (0, 0)), mode="edge")
    out = np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(values.shape[1])], 1)
    return out / window


def path_along(points_m: np.ndarray, start_pose: np.ndarray, clearance_m: Callable[[np.ndarray], np.ndarray],
               smoothing_m: float = SMOOTHING_M) -> ViewPath:
    """The view path from ``start_pose`` (4x4, m) along the centreline polyline ``points_m`` (N, 3) [m, world],
    which runs forward from near the camera: smoothed over ``smoothing_m``, resampled every PATH_STEP_M, cut from
    its point nearest the camera, and ended before the first pose whose camera position ``clearance_m`` (points
    (M, 3) -> distances to tissue (M,), m) puts closer than CAMERA_CLEARANCE_M to tissue."""
    pts = np.asarray(points_m, np.float64).reshape(-1, 3)
    start_pose = np.asarray(start_pose, np.float64).reshape(4, 4)
    if len(pts) < 2 or not np.isfinite(pts).all():
        raise SceneError("a view path needs a centreline of at least two finite points")
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0.0:
        raise SceneError("a view path needs a centreline of non-zero length")
    s = np.arange(0.0, arc[-1] + 0.5 * PATH_STEP_M, PATH_STEP_M)
    even = np.stack([np.interp(s, arc, pts[:, k]) for k in range(3)], 1)
    window = max(1, int(round(smoothing_m / PATH_STEP_M)))
    centre = _smooth(even, window)
    tangent = _smooth(np.gradient(centre, PATH_STEP_M, axis=0), window)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    first = int(np.argmin(np.linalg.norm(centre - start_pose[:3, 3], axis=1)))
    centre, tangent = centre[first:], tangent[first:]
    if len(centre) < 2:
        centre, tangent = np.vstack([centre, centre]), np.vstack([tangent, tangent])
    full = ViewPath(centre, tangent, start_pose, PATH_STEP_M, PATH_STEP_M * (len(centre) - 1))
    positions = np.array([full.pose_at_arc(i * PATH_STEP_M)[:3, 3] for i in range(len(centre))])
    blocked = np.flatnonzero(np.asarray(clearance_m(positions)) < CAMERA_CLEARANCE_M)
    last = (int(blocked[0]) - 1 if len(blocked) else len(centre) - 1)
    return ViewPath(centre, tangent, start_pose, PATH_STEP_M, PATH_STEP_M * max(last, 0))
