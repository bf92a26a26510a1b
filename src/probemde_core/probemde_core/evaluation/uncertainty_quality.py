"""Is the ensemble's uncertainty U any good? Per-pixel checks of the predicted std against the actual error.

Over valid ground-truth pixels: the Spearman rank correlation of std = sqrt(U) with |depth - gt| (does U rank
the errors?), the mean Gaussian negative log-likelihood of gt under N(depth, U) (nats per pixel, depths in
metres), and coverage: the observed share of pixels with |depth - gt| <= z_p * std for central levels p,
against p itself (a calibrated U lies on the diagonal; below it, U is overconfident).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import stats

from ..model.calibration import NOMINAL_LEVELS, NOMINAL_Z   # the calibration curve's levels
from ..errors import ProbeMDEError
from ..metrics import valid_ground_truth
from .stats import mean_ci95

#: Variance floor in the NLL, (1 micrometre)^2: a zero-variance pixel then costs a large, finite NLL
#: instead of infinity (and a perfectly predicted one a large negative, finite NLL).
VARIANCE_FLOOR_M2 = 1e-12
#: Nominal level of coverage_68 (within one std) and of coverage_95 (within 1.96 std).
COVERAGE_68_NOMINAL = math.erf(1.0 / math.sqrt(2.0))
COVERAGE_95_NOMINAL = 0.95
#: The scalar metrics of uncertainty_metrics (the calibration curve is apart, under "coverage").
UNCERTAINTY_KEYS = ("spearman_std_abs_error", "nll_gaussian", "coverage_68", "coverage_95")
_Z_68, _Z_95 = 1.0, float(stats.norm.ppf(0.975))

__all__ = ["NOMINAL_LEVELS", "VARIANCE_FLOOR_M2", "COVERAGE_68_NOMINAL", "COVERAGE_95_NOMINAL", "UNCERTAINTY_KEYS",
           "uncertainty_metrics", "depth_variance_m2", "aggregate_uncertainty"]


def depth_variance_m2(depth_m: np.ndarray, variance: np.ndarray, uncertainty: str = "depth") -> np.ndarray:
    """U as a depth variance in m^2: as is for 'depth'; for 'log_depth' (var of ln depth) by the delta method."""
    if uncertainty == "depth":
        return np.asarray(variance, dtype=np.float64)
    if uncertainty == "log_depth":
        return np.asarray(depth_m, dtype=np.float64) ** 2 * np.asarray(variance, dtype=np.float64)
    raise ProbeMDEError(f"uncertainty must be 'depth' or 'log_depth', got '{uncertainty}'")


def uncertainty_metrics(depth_m: np.ndarray, variance_m2: np.ndarray, gt_m: np.ndarray,
                        mask: np.ndarray | None = None) -> dict:
    """Spearman(std, |error|), Gaussian NLL (nats) and coverage per NOMINAL_LEVELS over valid gt pixels.

    Valid: gt finite and > 0, and ``mask`` where given. ``coverage`` maps each nominal level to its observed
    share; ``coverage_68`` / ``coverage_95`` are the shares within 1 and 1.96 std; ``pixels`` counts the valid.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    var = np.asarray(variance_m2, dtype=np.float64)
    gt = np.asarray(gt_m, dtype=np.float64)
    if depth.shape != gt.shape or var.shape != gt.shape:
        raise ProbeMDEError(f"depth {depth.shape}, variance {var.shape} and ground truth {gt.shape} differ in shape")
    valid = valid_ground_truth(gt, mask)
    d, v, g = depth[valid], var[valid], gt[valid]
    if not (np.isfinite(d).all() and np.isfinite(v).all() and (v >= 0).all()):
        raise ProbeMDEError("prediction has non-finite depths or non-finite / negative variances at valid pixels")
    err = np.abs(d - g)
    std = np.sqrt(v)
    if np.ptp(std) == 0 or np.ptp(err) == 0:        # a constant input has no ranking (spearmanr would warn)
        rho = float("nan")
    else:
        rho = float(stats.spearmanr(std, err).statistic)
    v_floor = np.maximum(v, VARIANCE_FLOOR_M2)
    nll = float(np.mean(0.5 * np.log(2.0 * np.pi * v_floor) + 0.5 * err ** 2 / v_floor))
    inside = err[None, :] <= NOMINAL_Z[:, None] * std[None, :]            # (levels, pixels)
    observed = inside.mean(axis=1)
    return {"spearman_std_abs_error": rho, "nll_gaussian": nll,
            "coverage": {p: float(o) for p, o in zip(NOMINAL_LEVELS, observed)},
            "coverage_68": float(np.mean(err <= _Z_68 * std)), "coverage_95": float(np.mean(err <= _Z_95 * std)),
            "pixels": int(err.size)}


def aggregate_uncertainty(per_scene: Sequence[dict]) -> dict:
    """Mean and 95 % CI across scenes of each UNCERTAINTY_KEYS entry, and the mean calibration curve."""
    mean, ci = {}, {}
    for k in UNCERTAINTY_KEYS:
        mean[k], ci[k] = mean_ci95([m[k] for m in per_scene])
    curve = [mean_ci95([m["coverage"][p] for m in per_scene]) for p in NOMINAL_LEVELS]
    return {"mean": mean, "ci95": ci,
            "calibration": {"nominal": list(NOMINAL_LEVELS), "observed_mean": [c[0] for c in curve],
                            "observed_ci95": [c[1] for c in curve]},
            "scenes": len(per_scene)}
