"""Statistics shared by the benchmark, the session and the exhaustive protocol: mean +/- 95 % CI across
scenes, paired comparisons, timing summaries, and strict-JSON cleaning of results."""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy import stats

from ..metrics import HIGHER_IS_BETTER, METRIC_KEYS

__all__ = ["mean_ci95", "summarise_runs", "paired_comparison", "timing_summary", "json_clean"]


def mean_ci95(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and 95 % confidence half-width (Student t, n - 1 dof; None for fewer than two values)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), None
    if len(x) < 2:
        return float(x.mean()), None
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(half)


def summarise_runs(per_scene: Sequence[Sequence[dict]], probes: Sequence[int]) -> list[dict]:
    """The ``results`` entries of one strategy: per probe count, mean and ci95 of every metric across scenes.

    ``per_scene[s][i]`` is the metrics dict of scene s after ``probes[i]`` probes.
    """
    entries = []
    for i, n in enumerate(probes):
        mean, ci = {}, {}
        for k in METRIC_KEYS:
            mean[k], ci[k] = mean_ci95([run[i][k] for run in per_scene])
        entries.append({"probes": int(n), "mean": mean, "ci95": ci, "scenes": len(per_scene)})
    return entries


def paired_comparison(ours: Sequence[dict], theirs: Sequence[dict]) -> dict:
    """Per metric: paired differences ours - theirs across scenes; mean, ci95, t-test and Wilcoxon p, who wins."""
    out = {}
    for k in METRIC_KEYS:
        a = np.array([m[k] for m in ours], dtype=np.float64)
        b = np.array([m[k] for m in theirs], dtype=np.float64)
        ok = np.isfinite(a) & np.isfinite(b)
        d = a[ok] - b[ok]
        mean, half = mean_ci95(d)
        p_t = p_w = None
        if len(d) >= 2 and np.any(d != 0):
            p_t = float(stats.ttest_rel(a[ok], b[ok]).pvalue)
            try:
                p_w = float(stats.wilcoxon(d).pvalue)
            except ValueError:
                p_w = None
        better = (mean > 0) if HIGHER_IS_BETTER[k] else (mean < 0)
        out[k] = {"mean_difference": mean, "ci95": half, "p_ttest": p_t, "p_wilcoxon": p_w,
                  "scenes": int(len(d)), "reference_better": bool(better) if np.any(d != 0) else None}
    return out


def timing_summary(seconds: Sequence[float]) -> dict:
    """Mean, median and 95th percentile in milliseconds of durations given in seconds."""
    x = np.asarray(seconds, dtype=np.float64) * 1e3
    if len(x) == 0:
        return {"mean_ms": None, "median_ms": None, "p95_ms": None, "count": 0}
    return {"mean_ms": float(x.mean()), "median_ms": float(np.median(x)), "p95_ms": float(np.percentile(x, 95)),
            "count": int(len(x))}


def json_clean(obj: Any) -> Any:
    """NaN/inf -> None and numpy scalars/arrays -> Python, so the JSON is strict."""
    if isinstance(obj, dict):
        return {k: json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
