"""The paper's eight depth metrics (Evaluation Metrics section), over valid ground-truth pixels.

AbsRel, SqRel (divided by d, as the paper writes it), RMSE and Log RMSE, ScInv (the paper's
lambda = 1/2 form, without a square root) and the threshold accuracies delta < 1.25^t. Depths in
metres in, the same units out (SqRel and RMSE in metres; reports convert to millimetres).
"""
from __future__ import annotations

import numpy as np

from .errors import ProbeMDEError

METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "log_rmse", "sc_inv", "delta1", "delta2", "delta3")
#: True where a larger value is better
HIGHER_IS_BETTER = {k: k.startswith("delta") for k in METRIC_KEYS}


def valid_ground_truth(gt: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(H, W) pixels that are evaluated: finite, positive ground truth, and ``mask`` where given; ProbeMDEError
    if the mask does not fit or no pixel is left."""
    gt = np.asarray(gt, dtype=np.float64)
    valid = np.isfinite(gt) & (gt > 0)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != gt.shape:
            raise ProbeMDEError(f"mask shape {mask.shape} does not match ground truth {gt.shape}")
        valid &= mask
    if not valid.any():
        raise ProbeMDEError("no valid ground-truth pixel to evaluate (all NaN, non-positive or masked)")
    return valid


def depth_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    """Metrics of predicted depth ``pred`` against ground truth ``gt`` (same shape, metres).

    Pixels with non-finite or non-positive gt are ignored, and so are pixels where ``mask`` is False.
    A prediction must be finite and positive wherever it is evaluated.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ProbeMDEError(f"prediction shape {pred.shape} does not match ground truth {gt.shape}")
    valid = valid_ground_truth(gt, mask)
    d, p = gt[valid], pred[valid]
    if not (np.isfinite(p).all() and (p > 0).all()):
        raise ProbeMDEError("prediction has non-finite or non-positive depths at valid pixels")
    n = d.size
    err = d - p
    log_err = np.log(d) - np.log(p)
    ratio = np.maximum(p / d, d / p)
    return {
        "abs_rel": float(np.mean(np.abs(err) / d)),
        "sq_rel": float(np.mean(err ** 2 / d)),
        "rmse": float(np.sqrt(np.mean(err ** 2))),
        "log_rmse": float(np.sqrt(np.mean(log_err ** 2))),
        "sc_inv": float(np.mean(log_err ** 2) - 0.5 * np.sum(log_err) ** 2 / n ** 2),
        "delta1": float(np.mean(ratio < 1.25)),
        "delta2": float(np.mean(ratio < 1.25 ** 2)),
        "delta3": float(np.mean(ratio < 1.25 ** 3)),
    }
