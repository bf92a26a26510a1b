"""Where the arm benchmark's simulated probing time goes, probe by probe, and what the move to the ray follows.

    python -m bench.probe_phases [--scenes N] [--strategy S] [--arm-order travel|given] [--arm-transit direct|channel]

Runs ``probemde benchmark --probe arm`` (both arms, the arm-touch ensemble, 5 x 5 targets, 2 re-plans) on the first N
validation scenes for one strategy and splits every probe's simulated seconds into the move onto the ray (the tare,
the transit from where the arm was, the extension), the trace along the ray, and what follows the last sample (the
back-off to the park pose, or the retraction). For the moves it prints the correlation of their duration with the
tip's path length, the tip's straight distance, the tube rotations and the largest extension change: what a travel
order has to shorten (arm.ordering).
"""
from __future__ import annotations

import argparse
import platform

import numpy as np
import torch

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.arm_config import arm_selection, load_arm_configs
from probemde_core.arm.probe import ProbeResult
from probemde_core.sensing.arm_sensor import ArmWorld
from probemde_core.config import split_seed_ranges
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning.planners import with_arm_touch_options

from bench.validation import arm_study_weights

ON_RAY_M = 3e-4          # a commanded tip this close to the target's ray is on it


def phases(r: ProbeResult) -> tuple[float, float, float, np.ndarray | None]:
    """Seconds of (move onto the ray, trace, after the last sample) of one probe, and the move's features (tip
    path m, tip straight distance m, rotation rad, extension change m), None without a move."""
    t = r.time_s
    if len(t) < 2:
        return 0.0, 0.0, float(r.duration_s), None
    tips = r.commanded_tip_m
    along = tips @ r.ray_m
    on = np.linalg.norm(tips - along[:, None] * r.ray_m, axis=1) < ON_RAY_M
    first = int(np.argmax(on)) if on.any() else len(t)
    moved = float(t[first - 1]) if first > 0 else 0.0
    features = None
    if 0 < first < len(t):
        a = r.actuators
        features = np.array([np.linalg.norm(np.diff(tips[:first + 1], axis=0), axis=1).sum(),
                             np.linalg.norm(tips[first] - tips[0]),
                             np.abs(a[first, [0, 2]] - a[0, [0, 2]]).sum(),
                             np.abs(a[first, [1, 3]] - a[0, [1, 3]]).max(), float(t[first - 1] - t[0])])
    return moved, float(t[-1]) - moved, float(r.duration_s - t[-1]), features


def run(scenes: int, strategy: str, order: str, transit: str) -> list[ProbeResult]:
    """Every ProbeResult of one strategy's arm benchmark on the first ``scenes`` validation scenes."""
    world = ArmWorld(load_arm_configs(arm_selection("both")), order=order, transit=transit)
    touchers = []
    toucher = world.toucher

    def keep(frame, name):
        touchers.append(toucher(frame, name))
        return touchers[-1]

    world.toucher = keep
    first = split_seed_ranges()["val"][0]
    bm.run_benchmark(Ensemble.load(arm_study_weights()), list(range(first, first + scenes)), strategies=[strategy],
                     planner_config=with_arm_touch_options({}, [strategy]), world=world, split="val", retries=2)
    return [r for t in touchers for r in t.results]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=int, default=3, help="validation scenes (default: 3)")
    p.add_argument("--strategy", default="random", help="benchmark strategy (default: random)")
    p.add_argument("--arm-order", choices=("travel", "given"), default="travel")
    p.add_argument("--arm-transit", choices=("direct", "channel"), default="direct")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    records = run(args.scenes, args.strategy, args.arm_order, args.arm_transit)
    per_probe = [phases(r) for r in records]
    split = np.array([ph[:3] for ph in per_probe])
    feats = np.array([ph[3] for ph in per_probe if ph[3] is not None])
    total = split.sum()
    print(f"{platform.processor() or platform.machine()}; {args.scenes} validation scenes, {args.strategy}, "
          f"order {args.arm_order}, transit {args.arm_transit}: {len(records)} probes, "
          f"{total / args.scenes:.1f} simulated s per scene, {total / len(records):.2f} s per probe\n")
    print("| phase | share of the simulated time | s per probe |\n|---|---:|---:|")
    for name, col in zip(("move onto the ray (tare, transit, extension)", "trace along the ray",
                          "after the trace (back-off to park, or retraction)"), split.T):
        print(f"| {name} | {100 * col.sum() / total:.1f} % | {col.mean():.2f} |")
    if len(feats) > 2:
        print(f"\nthe {len(feats)} moves onto the ray: mean tip path {1e3 * feats[:, 0].mean():.1f} mm, straight "
              f"{1e3 * feats[:, 1].mean():.1f} mm; correlation of their duration with")
        for k, name in enumerate(("the tip's path length", "the tip's straight distance", "the tube rotations",
                                  "the largest extension change")):
            print(f"- {name}: {np.corrcoef(feats[:, 4], feats[:, k])[0, 1]:.2f}")
    print(f"\nreproduce: python -m bench.probe_phases --scenes {args.scenes} --strategy {args.strategy} "
          f"--arm-order {args.arm_order} --arm-transit {args.arm_transit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
