"""Two benchmark runs of the same scenes, paired per scene and strategy: what a change of setting (e.g.
``--arm-transit``, ``--arm-order``) did to accuracy, contacts and simulated probing time.

    python -m bench.compare_runs A.json B.json [--label-a A] [--label-b B] [--metrics abs_rel,rmse] [--equal-time]
        [--plot PNG]

A and B are ``probemde benchmark --json`` files over the same seeds. For every strategy in both: the mean at the end
of the budget in A and in B, the mean per-scene difference B − A with its 95 % CI, the paired t-test p and the
difference relative to A's mean; for the metrics, attempts, contacts and (with the arm) simulated probing seconds.
``--equal-time`` (arm runs) also pairs A at its end with B when it had probed as many simulated seconds, B's metric
interpolated linearly between its iterations (for a setting that buys accuracy with surgery time, e.g. re-plans).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
from scipy import stats

from probemde_core.errors import ProbeMDEError


def end_values(doc: dict, strategy: str, key: str) -> np.ndarray:
    """Per scene, the value of ``key`` (a metric, 'attempts', 'contacts' or 'probing_s') after the last iteration."""
    per = doc["per_scene"][strategy]
    if key in ("attempts", "contacts", "probing_s"):
        if key not in per:
            raise ProbeMDEError(f"the run has no per-scene '{key}' for {strategy} (written since 2026-12-22)")
        return np.array([run[-1] for run in per[key]], dtype=np.float64)
    return np.array([run[-1][key] for run in per["metrics"]], dtype=np.float64)


def values_at_seconds(doc: dict, strategy: str, key: str, seconds: np.ndarray) -> np.ndarray:
    """Per scene, the metric ``key`` when the run had spent ``seconds`` of simulated probing (linear between its
    iterations; its last value past its end)."""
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
    """{strategy: {key: paired(...)}} over the strategies both runs have, on the same scenes."""
    out: dict[str, dict[str, dict]] = {}
    for s in [s for s in doc_a["per_scene"] if s in doc_b["per_scene"]]:
        if doc_a["per_scene"][s]["seeds"] != doc_b["per_scene"][s]["seeds"]:
            raise ProbeMDEError(f"the runs differ in their scenes for {s}: pair runs over the same --seeds")
        keys = metrics + [k for k in ("attempts", "contacts", "probing_s") if k in doc_a["per_scene"][s]
                          and k in doc_b["per_scene"][s]]
        out[s] = {k: paired(end_values(doc_a, s, k), end_values(doc_b, s, k)) for k in keys}
    if not out:
        raise ProbeMDEError("the runs have no strategy in common")
    return out


def table(result: dict, label_a: str, label_b: str) -> str:
    """Markdown: one row per strategy and measure."""
    rows = [f"| strategy | measure | {label_a} | {label_b} | {label_b} − {label_a} (95 % CI) | p | relative |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for s, per in result.items():
        for k, r in per.items():
            scale, unit = (1e3, " mm") if k == "rmse" else (1.0, "")
            rows.append(f"| {s} | {k}{unit} | {r['a'] * scale:.4g} | {r['b'] * scale:.4g} | "
                        f"{r['diff'] * scale:+.4g} ± {r['ci95'] * scale:.3g} | {r['p']:.3g} | "
                        f"{100 * r['rel']:+.1f} % |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", type=Path, help="the reference run (probemde benchmark --json)")
    p.add_argument("b", type=Path, help="the run compared with it, over the same seeds")
    p.add_argument("--label-a", default="A")
    p.add_argument("--label-b", default="B")
    p.add_argument("--metrics", default="abs_rel,rmse", help="comma-separated metric keys (default abs_rel,rmse)")
    p.add_argument("--equal-time", action="store_true",
                   help="also compare A at its end with B at A's simulated probing seconds (arm runs)")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="write AbsRel and RMSE against simulated probing seconds for both runs (arm runs)")
    args = p.parse_args(argv)
    try:
        docs = [json.loads(path.read_text()) for path in (args.a, args.b)]
        metrics = [m for m in args.metrics.split(",") if m]
        result = compare(*docs, metrics)
        at_time = compare_at_equal_time(*docs, metrics) if args.equal_time else None
        if args.plot is not None:
            from probemde_core.evaluation.benchmark_figures import plot_metrics_vs_seconds
            plot_metrics_vs_seconds({args.label_a: docs[0], args.label_b: docs[1]}, args.plot)
    except (OSError, ValueError, KeyError, ProbeMDEError) as exc:
        print(f"compare_runs: {exc}", file=sys.stderr)
        return 2
    scenes = len(next(iter(docs[0]["per_scene"].values()))["seeds"])
    print(f"{scenes} scenes, paired per scene; {args.label_a} = {args.a}, {args.label_b} = {args.b}\n")
    print(table(result, args.label_a, args.label_b))
    if at_time is not None:
        print(f"\nAt equal simulated probing time: {args.label_a} at its end, {args.label_b} when it had probed as "
              f"many seconds\n")
        print(table(at_time, args.label_a, f"{args.label_b} at {args.label_a}'s seconds"))
    q = shlex.quote
    print(f"\nreproduce: python -m bench.compare_runs {q(str(args.a))} {q(str(args.b))} --label-a {q(args.label_a)} "
          f"--label-b {q(args.label_b)}" + (" --equal-time" if args.equal_time else "")
          + (f" --plot {q(str(args.plot))}" if args.plot is not None else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
