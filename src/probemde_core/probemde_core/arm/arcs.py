"""Closed-form constant-curvature kinematics of the two-tube arm (numpy): the reference the URDF chain is
tested against, and the fast sweep the workspace table is built from.

Model (dominant-stiffness, no torsion; Webster & Jones 2010): the exposed part of a tube of extension l
is a straight piece max(0, l - Lc) followed by an arc of length min(l, Lc) with the tube's pre-curvature,
bending in the tube's own x-z plane. Tube frames are carried along without twist, so the inner tube's
bending plane is turned by (inner rotation - outer rotation) about the outer tube's tip axis.
Actuators a = (outer rotation rad, outer extension m, inner rotation rad, inner extension m), the inner
extension being measured from the outer tube's tip.
"""
from __future__ import annotations

import math

import numpy as np

from .arm_config import ArmConfig

N_ACTUATORS = 4
ACTUATOR_NAMES = ("outer_rotation_rad", "outer_extension_m", "inner_rotation_rad", "inner_extension_m")


def rot_z(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(np.shape(theta) + (4, 4))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = R[..., 3, 3] = 1.0
    return R


def trans_z(d: np.ndarray) -> np.ndarray:
    T = np.broadcast_to(np.eye(4), np.shape(d) + (4, 4)).copy()
    T[..., 2, 3] = d
    return T


def arc(kappa: float, s: np.ndarray) -> np.ndarray:
    """Pose (..., 4, 4) at arc length s along an arc of curvature kappa bending toward +x."""
    s = np.asarray(s, dtype=np.float64)
    a = kappa * s
    c, sn = np.cos(a), np.sin(a)
    T = np.broadcast_to(np.eye(4), s.shape + (4, 4)).copy()
    T[..., 0, 0], T[..., 0, 2], T[..., 2, 0], T[..., 2, 2] = c, sn, -sn, c
    if kappa == 0:
        T[..., 2, 3] = s
    else:
        T[..., 0, 3] = (1.0 - c) / kappa
        T[..., 2, 3] = sn / kappa
    return T


def split_extension(ext: np.ndarray, curved_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(straight exposed length, curved exposed length) of a tube extended by ``ext``."""
    ext = np.asarray(ext, dtype=np.float64)
    return np.maximum(0.0, ext - curved_length_m), np.minimum(ext, curved_length_m)


def base_transform(cfg: ArmConfig) -> np.ndarray:
    """4x4 pose of the tilted channel exit in camera_optical."""
    t = math.radians(cfg.endoscope.clearance_tilt_deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]]
    T[:3, 3] = cfg.endoscope.arm_base_xyz_m
    return T


def tip_pose_channel(cfg: ArmConfig, actuators: np.ndarray, curvature_scale=(1.0, 1.0)) -> np.ndarray:
    """Probe-tip pose (B, 4, 4) in the channel-exit frame, closed form."""
    a = np.asarray(actuators, dtype=np.float64).reshape(-1, N_ACTUATORS)
    T = rot_z(a[:, 0])
    rel = [a[:, 0], a[:, 2] - a[:, 0]]
    for i, (tube, ext) in enumerate(((cfg.outer, a[:, 1]), (cfg.inner, a[:, 3]))):
        if i == 1:
            T = T @ rot_z(rel[1])
        straight, curved = split_extension(ext, tube.curved_length_m)
        T = T @ trans_z(straight) @ arc(tube.curvature_per_m * curvature_scale[i], curved)
    return T @ trans_z(np.full(len(a), cfg.probe_wire.length_m))


def tip_position(cfg: ArmConfig, actuators: np.ndarray, curvature_scale=(1.0, 1.0)) -> np.ndarray:
    """Probe-tip positions (B, 3) in camera_optical, closed form."""
    T = base_transform(cfg) @ tip_pose_channel(cfg, actuators, curvature_scale)
    return T[:, :3, 3]


def body_axis_camera(cfg: ArmConfig, actuators: np.ndarray, points_per_tube: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form points (B, 2 * points_per_tube, 3) in camera_optical along both tubes' exposed backbone (channel
    exit to the inner tube's end, the probe wire left out) and each point's tube radius (m): the fast form of
    body.body_axis that the reachability mask uses."""
    a = np.asarray(actuators, dtype=np.float64).reshape(-1, N_ACTUATORS)
    f = np.linspace(0.0, 1.0, points_per_tube)[None]                                # (1, n)
    T = rot_z(a[:, 0])[:, None]                                                     # (B, 1, 4, 4)
    points = []
    for i, (tube, ext) in enumerate(((cfg.outer, a[:, 1]), (cfg.inner, a[:, 3]))):
        if i == 1:
            T = T @ rot_z(a[:, 2] - a[:, 0])[:, None]
        straight, _ = split_extension(ext, tube.curved_length_m)
        s = f * ext[:, None]                                                         # (B, n) arc length
        along = trans_z(np.minimum(s, straight[:, None])) @ arc(tube.curvature_per_m,
                                                                 np.maximum(0.0, s - straight[:, None]))
        poses = T @ along                                                            # (B, n, 4, 4)
        points.append(poses[..., :3, 3])
        T = poses[:, -1:]
    base = base_transform(cfg)
    p = np.concatenate(points, axis=1) @ base[:3, :3].T + base[:3, 3]
    radius = np.repeat([cfg.outer.outer_diameter_m / 2.0, cfg.inner.outer_diameter_m / 2.0], points_per_tube)
    return p, radius

