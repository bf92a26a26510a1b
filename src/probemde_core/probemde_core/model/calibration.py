"""Variance calibration: a scale s so that the intervals depth ± z_p sqrt(s U) cover a share p of the errors.

Fitted on validation frames (never test scenes) over the whole calibration curve (NOMINAL_LEVELS, which
uncertainty_quality reports too): s minimises the summed squared gap between observed and nominal coverage. One s
per number of touches (a table, interpolated linearly in the count and held beyond its ends): held-out errors
without touches exceed training errors by more than with many touches, so one scalar cannot fit both. Within one
image s is a constant, so it keeps U's ranking, the gradient's direction and the ordering of candidate touches.
"""
from __future__ import annotations

from statistics import NormalDist
from typing import Any, Sequence

import numpy as np

from ..errors import ProbeMDEError
from ..metrics import valid_ground_truth

#: Nominal central coverage levels p of the calibration curve.
NOMINAL_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
#: z_p of each nominal level: |N(0, 1)| <= z_p with probability p (the standard library's normal: no scipy
#: import on the MDE server's start-up path).
NOMINAL_Z = np.array([NormalDist().inv_cdf(0.5 + 0.5 * p) for p in NOMINAL_LEVELS])

#: Log10 range and resolution of the scale search.
_LOG10_RANGE, _STEPS = (-3.0, 3.0), 1201


def standardised_errors(depth_m: np.ndarray, variance_m2: np.ndarray, gt_m: np.ndarray) -> np.ndarray:
    """|depth - gt| / sqrt(U) over the valid ground-truth pixels with U > 0 (flat float64)."""
    depth, var, gt = (np.asarray(a, dtype=np.float64) for a in (depth_m, variance_m2, gt_m))
    valid = valid_ground_truth(gt) & np.isfinite(depth) & np.isfinite(var) & (var > 0)
    return np.abs(depth[valid] - gt[valid]) / np.sqrt(var[valid])


def fit_variance_scale(ratios: Sequence[np.ndarray]) -> float:
    """The scale s of U whose calibration curve is closest to the diagonal, for per-frame standardised errors.

    Each frame weighs the same (as in the benchmark's per-scene coverage); ProbeMDEError if there is no pixel.
    """
    frames = [np.sort(np.asarray(r, dtype=np.float64)) for r in ratios if len(r)]
    if not frames:
        raise ProbeMDEError("cannot calibrate the variance: no valid pixel with a positive variance")
    scales = np.logspace(*_LOG10_RANGE, _STEPS)
    limits = NOMINAL_Z[None, :] * np.sqrt(scales)[:, None]                       # (scales, levels)
    observed = np.mean([np.searchsorted(r, limits, side="right") / len(r) for r in frames], axis=0)
    gap = ((observed - np.asarray(NOMINAL_LEVELS)[None, :]) ** 2).sum(axis=1)
    return float(scales[int(np.argmin(gap))])


def scale_for_touches(scale: float | dict, touches: np.ndarray | int) -> np.ndarray:
    """The variance scale for images with ``touches`` touched points: a scalar, or the table
    {"touches": [n...], "scale": [s...]} interpolated linearly in n (held constant beyond its ends)."""
    n = np.asarray(touches, dtype=np.float64)
    if isinstance(scale, dict):
        return np.interp(n, np.asarray(scale["touches"], np.float64), np.asarray(scale["scale"], np.float64))
    return np.full(n.shape, float(scale))


def check_scale(scale: Any, where: str) -> float | dict:
    """A variance scale as stored in ensemble.json (positive number, or a table of positive numbers over
    increasing touch counts), or ProbeMDEError naming ``where``."""
    if isinstance(scale, bool):
        raise ProbeMDEError(f"{where}: variance_scale must be a positive number or a table, got {scale!r}")
    if isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0:
        return float(scale)
    if isinstance(scale, dict) and set(scale) == {"touches", "scale"}:
        n, s = scale["touches"], scale["scale"]
        ok = (isinstance(n, list) and isinstance(s, list) and len(n) == len(s) >= 1
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in n + s))
        if ok and np.all(np.diff(n) > 0) and np.all(np.isfinite(s)) and min(s) > 0:
            return {"touches": [float(x) for x in n], "scale": [float(x) for x in s]}
    raise ProbeMDEError(f"{where}: variance_scale must be a positive number or "
                        f"{{touches: [increasing counts], scale: [positive numbers]}}, got {scale!r}")
