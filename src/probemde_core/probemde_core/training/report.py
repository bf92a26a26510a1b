"""Reporting: the variance scale fitted on validation frames, validation metrics of a trained ensemble and the
RGB-only model, and their log lines."""
from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np

from ..data.dataset import load_split
from ..errors import CheckpointError
from ..model.sparse import random_indices
from .batches import MIN_TOUCH_DEPTH_M, touch_noise_m


#: Touch counts the variance scale is fitted over: the benchmark's 0..25 probes.
CALIBRATION_TOUCHES = (0, 5, 10, 15, 20, 25)


def _predictions(ens, arr, n: int, seed: int, touch_noise: dict | None = None) -> list:
    """The ensemble's predictions of every frame of ``arr`` with ``n`` random touches (seeded per frame): the
    ground-truth depth, plus noise drawn from ``touch_noise`` if given (batches.touch_noise_m)."""
    preds = []
    for i in range(0, len(arr), 16):
        pts = []
        for j, depth in enumerate(arr.depth[i:i + 16]):
            rng = np.random.default_rng([seed, i + j, n])
            flat = random_indices(depth, n, rng)
            v, u = np.divmod(flat, depth.shape[1])
            touched = depth.reshape(-1)[flat] + touch_noise_m(len(flat), touch_noise, rng).numpy()
            pts.append(np.stack([u, v, np.maximum(touched, MIN_TOUCH_DEPTH_M)], 1).astype(np.float64))
        preds.extend(ens.predict_batch(list(arr.rgb[i:i + 16]), pts, gradient=False))
    return preds


def fit_calibration(ensemble_dir: str | os.PathLike, data_dir: str | os.PathLike, split: str = "val", seed: int = 0,
                    limit: int | None = None, touches: tuple[int, ...] = CALIBRATION_TOUCHES,
                    touch_noise: dict | None = None) -> dict:
    """The variance-scale table {"touches", "scale"} of an ensemble's raw U on a split's frames: one
    calibration.fit_variance_scale per touch count."""
    from ..model.calibration import fit_variance_scale, standardised_errors
    from ..model.ensemble import Ensemble

    ens = Ensemble.load(ensemble_dir, variance_scale=1.0)
    arr = load_split(data_dir, split, ens.resolution, limit=limit)
    scales = [fit_variance_scale([standardised_errors(p.depth, p.variance, g) for p, g in
                                  zip(_predictions(ens, arr, n, seed, touch_noise), arr.depth)]) for n in touches]
    return {"touches": [float(n) for n in touches], "scale": scales}


def validation_metrics(ensemble_dir: str | os.PathLike, data_dir: str | os.PathLike, touches: tuple[int, ...] = (0, 25),
                       split: str = "val", seed: int = 0, limit: int | None = None) -> dict:
    """Mean depth metrics and uncertainty metrics of the ensemble with ``touches`` random ground-truth points, and the
    RGB-only model's depth metrics."""
    from ..model.ensemble import Ensemble, load_rgb_only
    from ..metrics import depth_metrics
    from ..evaluation.uncertainty_quality import UNCERTAINTY_KEYS, uncertainty_metrics

    ens = Ensemble.load(ensemble_dir)
    arr = load_split(data_dir, split, ens.resolution, limit=limit)
    out: dict[str, Any] = {"split": split, "frames": len(arr), "touches": {}, "uncertainty": {}}
    for n in touches:
        preds = _predictions(ens, arr, n, seed)
        rows = [depth_metrics(p.depth, g) for p, g in zip(preds, arr.depth)]
        out["touches"][str(n)] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        unc = [uncertainty_metrics(p.depth, p.variance, g) for p, g in zip(preds, arr.depth)]
        out["uncertainty"][str(n)] = {k: float(np.nanmean([u[k] for u in unc])) for k in UNCERTAINTY_KEYS}
    try:
        rgb_only = load_rgb_only(ensemble_dir)
        preds = np.concatenate([rgb_only.predict_depth_batch(list(arr.rgb[i:i + 16])) for i in range(0, len(arr), 16)])
        rows = [depth_metrics(p, g) for p, g in zip(preds, arr.depth)]
        out["rgb_only"] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    except CheckpointError:
        out["rgb_only"] = None
    return out


def log_validation_metrics(metrics: dict, log: Callable[[str], None]) -> None:
    """One line per touch count (ensemble mean) and one for the RGB-only model; RMSE shown in mm."""
    for n, m in metrics["touches"].items():
        log(f"val ({metrics['frames']} frames), ensemble mean with {n} random touches: AbsRel {m['abs_rel']:.4f}  "
            f"RMSE {m['rmse'] * 1e3:.2f} mm  delta1 {m['delta1']:.3f}")
        u = metrics.get("uncertainty", {}).get(n)
        if u:
            log(f"    uncertainty: Spearman(std, |err|) {u['spearman_std_abs_error']:.3f}  within 1 std "
                f"{100 * u['coverage_68']:.1f} % (68.3)  within 1.96 std {100 * u['coverage_95']:.1f} % (95)")
    if metrics.get("rgb_only"):
        m = metrics["rgb_only"]
        log(f"val, RGB-only model: AbsRel {m['abs_rel']:.4f}  RMSE {m['rmse'] * 1e3:.2f} mm  delta1 {m['delta1']:.3f}")
