"""Two benchmark runs of the same scenes, paired per scene and strategy: what a change of setting (e.g.
``--arm-transit``, ``--arm-order``) did to accuracy, contacts and simulated probing time (``probemde compare``).

The runs are ``probemde benchmark --json`` documents over the same seeds. For every strategy in both: the mean at
the end of the budget in each, the mean per-scene difference B − A with its 95 % CI, the paired t-test p and the
difference relative to A's mean; at equal simulated time, A at its end against B when it had probed as long.
"""
from __future__ import annotations

import numpy as np
from scipy import stats

from probemde_core.errors import ProbeMDEError

#: per-scene counts a benchmark JSON may hold beside the metrics (arm runs)
COUNT_KEYS = ("attempts", "contacts", "probing_s")


def end_values(doc: dict, strategy: str, key: str) -> np.ndarray:
    """Per scene, the value of ``key`` (a metric, 'attempts', 'contacts' or 'probing_s' in s) after the last
    iteration."""
    per = doc["per_scene"][strategy]
    if key in COUNT_KEYS:
        if key not in per:
            raise ProbeMDEError(f"the run has no per-scene '{key}' for {strategy} (older benchmark JSONs lack it: run it again)")
        return np.array([run[-1] for run in per[key]], dtype=np.float64)
    return np.array([run[-1][key] for run in per["metrics"]], dtype=np.float64)


def values_at_seconds(doc: dict, strategy: str, key: str, seconds: np.ndarray) -> np.ndarray:
    """Per scene, the metric ``key`` when the run had spent ``seconds`` (s) of simulated probing (linear between
    its iterations; its last value past its end)."""
    per = doc["per_scene"][strategy]
    if "probing_s" not in per:
        raise ProbeMDEError(f"the run has no per-scene probing seconds for {strategy} (--equal-time needs arm runs)")
    return np.array([np.interp(t, np.asarray(s, dtype=np.float64), [m[key] for m in run])
                     for t, s, run in zip(seconds, per["probing_s"], per["metrics"])], dtype=np.float64)


def compare_at_equal_time(doc_a: dict, doc_b: dict, metrics: list[str]) -> dict[str, dict[str, dict]]:
    """{strategy: {metric: paired(A at its end, B at A's final simulated seconds)}}."""
    return {s: {k: paired(end_values(doc_a, s, k), values_at_seconds(doc_b, s, k, end_values(doc_a, s, "probing_s")))
                for k in metrics} for s in compare(doc_a, doc_b, [])}


def paired(a: np.ndarray, b: np.ndarray) -> dict:
    """Means of a and b, mean difference b − a, its 95 % CI half-width, paired t-test p, relative difference."""
    d = b - a
    half = float(stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    p = float(stats.ttest_rel(b, a).pvalue) if len(d) > 1 and d.std() > 0 else float("nan")
    return {"a": float(a.mean()), "b": float(b.mean()), "diff": float(d.mean()), "ci95": half, "p": p,
            "rel": float(d.mean() / a.mean()) if a.mean() else float("nan")}


def compare(doc_a: dict, doc_b: dict, metrics: list[str]) -> dict[str, dict[str, dict]]:
    """{strategy: {key: paired(...)}} over the strategies both runs have, on the same scenes: ``metrics`` and
    the counts both runs hold."""
    out: dict[str, dict[str, dict]] = {}
    for s in [s for s in doc_a["per_scene"] if s in doc_b["per_scene"]]:
        if doc_a["per_scene"][s]["seeds"] != doc_b["per_scene"][s]["seeds"]:
            raise ProbeMDEError(f"the runs differ in their scenes for {s}: pair runs over the same --seeds")
        keys = metrics + [k for k in COUNT_KEYS if k in doc_a["per_scene"][s] and k in doc_b["per_scene"][s]]
        out[s] = {k: paired(end_values(doc_a, s, k), end_values(doc_b, s, k)) for k in keys}
    if not out:
        raise ProbeMDEError("the runs have no strategy in common")
    return out


def table(result: dict, label_a: str, label_b: str) -> str:
    """Markdown: one row per strategy and measure (RMSE in mm)."""
    rows = [f"| strategy | measure | {label_a} | {label_b} | {label_b} − {label_a} (95 % CI) | p | relative |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for s, per in result.items():
        for k, r in per.items():
            scale, unit = (1e3, " mm") if k == "rmse" else (1.0, "")
            rows.append(f"| {s} | {k}{unit} | {r['a'] * scale:.4g} | {r['b'] * scale:.4g} | "
                        f"{r['diff'] * scale:+.4g} ± {r['ci95'] * scale:.3g} | {r['p']:.3g} | "
                        f"{100 * r['rel']:+.1f} % |")
    return "\n".join(rows)
