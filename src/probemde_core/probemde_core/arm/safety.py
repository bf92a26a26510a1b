"""Safety rules of a probe: the tip stops a bounded distance after it first feels tissue, and commanded
actuators never leave the joint limits.

``validate`` in config.py proves, for a given config, that stopping ``max_advance_after_crossing_m`` after
the first threshold crossing keeps the tip within ``max_penetration_m`` of the undeformed surface; these
functions enforce the stop and check the limits on every commanded sample.
"""
from __future__ import annotations

import numpy as np

from .arm_config import ArmConfig


def path_length_from(points_m: np.ndarray, start: int) -> np.ndarray:
    """Cumulative path length (T,) of a polyline (T, 3) measured from sample ``start`` (0 before it)."""
    seg = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return np.maximum(cum - cum[start], 0.0)


def advance_stop_index(commanded_tip_m: np.ndarray, first_crossing: int, cfg: ArmConfig) -> int | None:
    """Last sample the tip may reach after the first crossing, or None if the limit lies beyond the samples."""
    adv = path_length_from(commanded_tip_m, first_crossing)
    beyond = np.nonzero(adv > cfg.safety.max_advance_after_crossing_m)[0]
    return int(beyond[0]) - 1 if len(beyond) else None


def penetration_m(signed_distance_m: np.ndarray) -> float:
    """Deepest penetration (m, >= 0) of the tip into undeformed tissue over a trace."""
    sd = np.asarray(signed_distance_m, dtype=np.float64)
    return float(max(0.0, -sd.min())) if sd.size else 0.0


def within_joint_limits(actuators: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float = 1e-12) -> bool:
    """True if every commanded actuator vector (T, 4) lies inside [lower, upper]."""
    a = np.asarray(actuators, dtype=np.float64).reshape(-1, len(lower))
    return bool(np.all(a >= lower - tol) and np.all(a <= upper + tol))
