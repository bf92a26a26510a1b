"""How many scenes a paired test needs to show a planner's difference to a baseline, from one benchmark's JSON.

Takes the per-scene difference after the budget (mean d, standard deviation s over the scenes) and gives the
scenes for a two-sided paired test at level alpha with the given power if the true difference were d:
n = ((z_{1-alpha/2} + z_power) s / d)^2 (normal approximation). Size a fresh test block with it *before* running it.

    python -m bench.power out/test200830/standard_noise.json --planner lookahead \
        --baselines random,spaced_random,farthest_point
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from statistics import NormalDist

import numpy as np

from probemde_core.evaluation.paired_runs import end_values


def final_metric(doc: dict, strategy: str, metric: str) -> np.ndarray:
    """Per-scene ``metric`` after the last iteration of ``strategy`` (paired_runs.end_values, with a clear exit)."""
    try:
        return end_values(doc, strategy, metric)
    except KeyError as exc:
        raise SystemExit(f"error: the benchmark JSON has no per-scene {exc.args[0]!r} "
                         f"(strategies: {', '.join(doc.get('per_scene', {}))})") from None


def scenes_needed(diff: np.ndarray, alpha: float = 0.05, power: float = 0.8) -> float:
    """Scenes for a two-sided paired test at ``alpha`` with ``power`` if the true mean difference is diff's."""
    z = NormalDist().inv_cdf(1 - alpha / 2) + NormalDist().inv_cdf(power)
    mean, sd = float(np.mean(diff)), float(np.std(diff, ddof=1))
    return math.inf if mean == 0 else (z * sd / mean) ** 2


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("json", type=Path, help="a `probemde benchmark --json` file")
    ap.add_argument("--planner", default="lookahead", help="the planner (default %(default)s)")
    ap.add_argument("--baselines", default="random,spaced_random,farthest_point", help="comma-separated")
    ap.add_argument("--metric", default="abs_rel", help="per-scene metric (default %(default)s)")
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--power", type=float, default=0.8)
    args = ap.parse_args(argv)
    doc = json.loads(args.json.read_text())
    ours = final_metric(doc, args.planner, args.metric)
    print(f"{args.planner} against each baseline, {args.metric} after the budget, {len(ours)} scenes in "
          f"{args.json}; scenes for a paired test at alpha {args.alpha:g} with power {args.power:g}:")
    print("| baseline | mean difference | relative | sd over scenes | scenes needed |")
    print("|---|---:|---:|---:|---:|")
    for name in [b for b in args.baselines.split(",") if b]:
        base = final_metric(doc, name, args.metric)
        diff = ours - base
        print(f"| {name} | {np.mean(diff):+.5f} | {100 * np.mean(diff) / np.mean(base):+.1f} % "
              f"| {np.std(diff, ddof=1):.5f} | {math.ceil(scenes_needed(diff, args.alpha, args.power))} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
