"""Reporting: validation metrics of a trained ensemble and the RGB-only model, and their log lines."""
from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np

from ..dataset import load_split
from ..errors import CheckpointError
from ..sparse import random_indices


def validation_metrics(ensemble_dir: str | os.PathLike, data_dir: str | os.PathLike, touches: tuple[int, ...] = (0, 25),
                       split: str = "val", seed: int = 0, limit: int | None = None) -> dict:
    """Mean AbsRel / RMSE (m) of the ensemble mean with ``touches`` random ground-truth points, and of the RGB-only model."""
    from ..ensemble import Ensemble, load_rgb_only
    from ..metrics import depth_metrics

    ens = Ensemble.load(ensemble_dir)
    arr = load_split(data_dir, split, ens.resolution, limit=limit)
    out: dict[str, Any] = {"split": split, "frames": len(arr), "touches": {}}
    for n in touches:
        rows = []
        for i in range(0, len(arr), 16):
            rgbs = list(arr.rgb[i:i + 16])
            pts = []
            for j, depth in enumerate(arr.depth[i:i + 16]):
                flat = random_indices(depth, n, np.random.default_rng([seed, i + j, n]))
                v, u = np.divmod(flat, depth.shape[1])
                pts.append(np.stack([u, v, depth.reshape(-1)[flat]], 1).astype(np.float64))
            preds = ens.predict_batch(rgbs, pts, gradient=False)
            rows.extend(depth_metrics(p.depth, g) for p, g in zip(preds, arr.depth[i:i + 16]))
        out["touches"][str(n)] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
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
    if metrics.get("rgb_only"):
        m = metrics["rgb_only"]
        log(f"val, RGB-only model: AbsRel {m['abs_rel']:.4f}  RMSE {m['rmse'] * 1e3:.2f} mm  delta1 {m['delta1']:.3f}")
