"""`probemde compare`: two benchmark runs of the same scenes, paired per scene and strategy - what a change of
setting (e.g. ``--arm-transit``, ``--arm-order``) did to accuracy, contacts and simulated probing time.

    probemde compare A.json B.json [--label-a A] [--label-b B] [--metrics abs_rel,rmse] [--equal-time] [--plot PNG]
"""
from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from probemde_core.errors import ProbeMDEError

DEFAULT_METRICS = "abs_rel,rmse"


def register(sub) -> None:
    """Add `probemde compare` to the command line."""
    p = sub.add_parser(
        "compare", help="pair two benchmark runs of the same scenes",
        description="A and B are `probemde benchmark --json` files over the same seeds. For every strategy in "
                    "both: the mean at the end of the budget in A and in B, the mean per-scene difference B - A "
                    "with its 95 % CI, the paired t-test p and the difference relative to A's mean; for the "
                    "metrics, attempts, contacts and (with the arm) simulated probing seconds. Prints a Markdown "
                    "table (RMSE in mm) and the command that reproduces it.")
    p.add_argument("a", type=Path, metavar="A.json", help="the reference run (probemde benchmark --json)")
    p.add_argument("b", type=Path, metavar="B.json", help="the run compared with it, over the same seeds")
    p.add_argument("--label-a", default="A", help="A's name in the table (default: A)")
    p.add_argument("--label-b", default="B", help="B's name in the table (default: B)")
    p.add_argument("--metrics", default=DEFAULT_METRICS,
                   help=f"comma-separated metric keys (default {DEFAULT_METRICS})")
    p.add_argument("--equal-time", action="store_true",
                   help="also compare A at its end with B when it had probed as many simulated seconds, B's metric "
                        "interpolated linearly between its iterations (arm runs; for a setting that buys accuracy "
                        "with surgery time, e.g. re-plans)")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="write AbsRel and RMSE against simulated probing seconds for both runs (arm runs)")
    p.set_defaults(func=run)


def _load(path: Path) -> dict:
    """A benchmark JSON; ProbeMDEError if it is not one."""
    try:
        doc = json.loads(path.read_text())
    except ValueError as exc:
        raise ProbeMDEError(f"{path} is not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("per_scene"), dict) or not doc["per_scene"]:
        raise ProbeMDEError(f"{path} holds no per-scene results (expected a probemde benchmark --json file)")
    return doc


def run(args: argparse.Namespace) -> int:
    from probemde_core.evaluation.paired_runs import compare, compare_at_equal_time, table

    docs = [_load(path) for path in (args.a, args.b)]
    metrics = [m for m in args.metrics.split(",") if m]
    try:
        result = compare(*docs, metrics)
        at_time = compare_at_equal_time(*docs, metrics) if args.equal_time else None
    except (KeyError, TypeError, IndexError) as exc:
        raise ProbeMDEError(f"the runs lack {exc} (probemde benchmark --json files, and --metrics keys they hold)"
                            ) from None
    if args.plot is not None:
        from probemde_core.evaluation.benchmark_figures import plot_metrics_vs_seconds
        plot_metrics_vs_seconds({args.label_a: docs[0], args.label_b: docs[1]}, args.plot)
    scenes = len(next(iter(docs[0]["per_scene"].values()))["seeds"])
    print(f"{scenes} scenes, paired per scene; {args.label_a} = {args.a}, {args.label_b} = {args.b}\n")
    print(table(result, args.label_a, args.label_b))
    if at_time is not None:
        print(f"\nAt equal simulated probing time: {args.label_a} at its end, {args.label_b} when it had probed as "
              f"many seconds\n")
        print(table(at_time, args.label_a, f"{args.label_b} at {args.label_a}'s seconds"))
    q = shlex.quote
    print(f"\nreproduce: probemde compare {q(str(args.a))} {q(str(args.b))} --label-a {q(args.label_a)} "
          f"--label-b {q(args.label_b)}" + (f" --metrics {q(args.metrics)}" if args.metrics != DEFAULT_METRICS else "")
          + (" --equal-time" if args.equal_time else "")
          + (f" --plot {q(str(args.plot))}" if args.plot is not None else ""))
    return 0
