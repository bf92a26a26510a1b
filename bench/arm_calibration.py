"""Fit the arm-touch ensemble's variance scale on sessions with the arms (validation scenes only).

The shipped scale per touch count was fitted on random noisy touches; after the arms' touches, clustered in the
near-wall band they reach, its intervals are overconfident (docs/BENCHMARKS.md). This runs the benchmark's loop
with both arms on validation scenes with the raw variance (scale 1), groups the predictions by iteration, fits one
scale per group after the first (calibration.fit_variance_scale, at the group's mean number of contacts; the
scale without touches stays the shipped one) and prints the coverage
within 1 and 1.96 std under the shipped table and under the fitted one. ``--check`` scores a table on other
scenes instead of fitting one.

    python -m bench.arm_calibration --seeds 100030:100060 --jobs 2 --json out/bench/arm_calibration.json
    python -m bench.arm_calibration --seeds 100060:100090 --jobs 2 --check out/bench/arm_calibration.json
"""
from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
from pathlib import Path

import numpy as np

from probemde_core.evaluation import benchmark as bm
from probemde_core.sensing.arm_sensor import ArmWorld
from probemde_core.model.calibration import fit_variance_scale, scale_for_touches, standardised_errors
from probemde_core.model.ensemble import Ensemble, arm_touch_weights
from probemde_core.parallel import map_in_processes
from probemde_core.planning.planners import with_arm_touch_options
from probemde_core.evaluation.uncertainty_quality import depth_variance_m2

from bench.validation import validation_seeds

#: the two interval widths the benchmark reports (nominal 68.3 % and 95 %)
Z_REPORTED = (1.0, 1.96)


def scene_errors(ensemble: Ensemble, seed: int, strategies: list[str],
                 retries: int) -> list[tuple[int, int, np.ndarray]]:
    """(iteration, contacts, raw standardised errors) of every prediction of every strategy on scene ``seed``."""
    options = with_arm_touch_options({}, strategies)
    planners = {n: bm.make_planner(n, **options.get(n, {})) for n in strategies}
    scene = bm.run_scene(ensemble, seed, planners, 5, 5, world=ArmWorld(), keep_arrays=True, retries=retries)
    space = getattr(ensemble, "uncertainty", "depth")
    out = []
    for run in scene.runs.values():
        for it, (p, contacts) in enumerate(zip(run.predictions, run.contacts)):
            var = depth_variance_m2(p.depth, p.variance, space)
            out.append((it, int(contacts), standardised_errors(p.depth, var, scene.depth_gt).astype(np.float32)))
    return out


def coverage(frames: list[tuple[int, np.ndarray]], table: dict) -> list[float]:
    """Mean share (%) of each frame's pixels within z std, z in Z_REPORTED, with U scaled by ``table``."""
    shares = [[float(np.mean(r <= z * np.sqrt(scale_for_touches(table, n)))) for z in Z_REPORTED]
              for n, r in frames]
    return [100.0 * float(v) for v in np.mean(shares, axis=0)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="100030:100060", help="validation scene seeds A:B (default %(default)s)")
    parser.add_argument("--weights", default=None, help="ensemble (default: the arm-touch one)")
    parser.add_argument("--strategies", default="spaced_random,probemde,lookahead",
                        help="planners whose sessions are pooled (default %(default)s)")
    parser.add_argument("--retries", type=int, default=2, help="re-plans per iteration (default %(default)s)")
    parser.add_argument("--jobs", type=int, default=1, help="scenes in this many processes (default 1)")
    parser.add_argument("--json", type=Path, default=None, help="write the fitted table and the coverage here")
    parser.add_argument("--check", type=Path, default=None, metavar="JSON",
                        help="score the table fitted in JSON (and the shipped one) on these scenes; fit nothing")
    args = parser.parse_args(argv)
    seeds = validation_seeds("arm calibration", ["--seeds", args.seeds])          # never a test scene
    weights = args.weights or arm_touch_weights()
    shipped = Ensemble.load(weights).variance_scale
    ensemble = Ensemble.load(weights, variance_scale=1.0)
    strategies = [s for s in args.strategies.split(",") if s]
    rows = map_in_processes(lambda s: scene_errors(ensemble, s, strategies, args.retries), list(seeds), args.jobs)
    frames = [f for scene in rows for f in scene]
    by_iteration = {it: [(n, r) for i, n, r in frames if i == it] for it in sorted({f[0] for f in frames})}
    if args.check is not None:
        fitted = json.loads(args.check.read_text())["fitted"]
    else:
        # without touches the arms change nothing: that scale stays the shipped one (fitted on more frames)
        later = [group for it, group in by_iteration.items() if it > 0]
        fitted = {"touches": [0.0] + [float(np.mean([n for n, _ in g])) for g in later],
                  "scale": [float(scale_for_touches(shipped, 0))] + [fit_variance_scale([r for _, r in g])
                                                                    for g in later]}
    print(f"{len(seeds)} validation scenes {seeds.start}:{seeds.stop}, {', '.join(strategies)}, both arms, "
          f"{args.retries} re-plans, ensemble {weights}; {'scoring' if args.check else 'fitting'} the scale")
    print("| iteration | contacts (mean) | shipped scale | fitted scale | within 1 / 1.96 std, shipped, % "
          "| fitted, % |")
    print("|---:|---:|---:|---:|---:|---:|")
    report = []
    for it, group in by_iteration.items():
        n_mean = float(np.mean([n for n, _ in group]))
        old, new = coverage(group, shipped), coverage(group, fitted)
        s_old, s_new = float(scale_for_touches(shipped, n_mean)), float(scale_for_touches(fitted, n_mean))
        print(f"| {it} | {n_mean:.1f} | {s_old:.3f} | {s_new:.3f} | {old[0]:.1f} / {old[1]:.1f} "
              f"| {new[0]:.1f} / {new[1]:.1f} |")
        report.append({"iteration": it, "contacts": n_mean, "frames": len(group), "shipped_scale": s_old,
                       "fitted_scale": s_new, "coverage_shipped_pct": old, "coverage_fitted_pct": new})
    print(f"nominal: 68.3 / 95.0 %; reproduce: python -m bench.arm_calibration "
          + " ".join(argv if argv is not None else sys.argv[1:]))
    doc = {"seeds": [seeds.start, seeds.stop], "strategies": strategies, "retries": args.retries,
           "weights": weights, "fitted": fitted, "shipped": shipped, "rows": report, "checked": args.check is not None,
           "machine": platform.processor() or platform.machine(), "date": datetime.date.today().isoformat()}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
