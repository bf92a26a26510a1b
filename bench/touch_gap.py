"""Where the gap between ideal and arm touches goes: reach, touch noise, and the sensor's depth offset.

    python -m bench.touch_gap [--seeds 100000:100008] [--strategies random,spaced_random] [--retries 2]
                              [--worlds ideal,reach,reach_bias,reach_spread,reach_noise,arm_raw,arm]
                              [--planner-option lookahead.candidates=32] [--weights DIR] [--json gap.json]

The same validation scenes, planners and budget (5 x 5 targets) under touch sensors that add one cause at a time:

* ``ideal``: the ground-truth depth at any valid pixel (the paper's simulation);
* ``reach``: the ground-truth depth, but only at pixels the arms reach in the predicted depth, with the body check
  (the planners' mask with the arm; every touch succeeds);
* ``reach_bias`` / ``reach_spread`` / ``reach_noise``: as ``reach``, plus the raw arm touch's bias only / its spread
  and slips only / all of it (config/touch_noise.yaml, without the sensor's depth offset: bias + offset);
* ``arm_raw``: the simulated arms with the sensor's depth offset set to 0 (the raw tip depth);
* ``arm``: the simulated arms as shipped (`probemde benchmark --probe arm`, the offset taken off).

The ensemble is the arm studies' (bench.validation.arm_study_weights: `noise_aware`; ``--weights`` another);
every world but ``ideal`` plans with the planner options for arm touches (planners.ARM_TOUCH_OPTIONS), under any
``--planner-option``. Prints AbsRel and RMSE at 0 and after the budget, per world and strategy, each strategy's
paired difference from the first one listed, and the command; ``--json`` keeps the per-scene metrics, so that runs
of planner variants on the same scenes can be paired.
"""
from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
import zlib
from pathlib import Path

import numpy as np

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.workspace import reachability_mask
from probemde_core.sensing.arm_sensor import ArmWorld
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning.planners import with_arm_touch_options
from probemde_core.evaluation.stats import json_clean, paired_comparison
from probemde_core.training.batches import touch_noise_m
from probemde_core.training.profile import load_touch_noise
from probemde_core.sensing.touch_sensor import GroundTruthWorld, ground_truth_touch
from probemde_nodes.cli.benchmark import planner_option

from bench.validation import arm_study_weights

WORLDS = ("ideal", "reach", "reach_bias", "reach_spread", "reach_noise", "arm_raw", "arm")


class ReachWorld(GroundTruthWorld):
    """Ground-truth touches, allowed where the arms reach in the predicted depth, with optional touch noise."""

    def __init__(self, cfgs, noise: dict | None = None, seed: int = 0):
        self.cfgs, self.noise, self.seed = cfgs, noise or {}, int(seed)
        self.name = "reach_ground_truth_touch"

    def allowed(self, frame):
        return lambda prediction: reachability_mask(frame.camera, prediction.depth, self.cfgs)

    def toucher(self, frame, strategy: str):
        rng = np.random.default_rng([self.seed, zlib.crc32(strategy.encode()),
                                     zlib.crc32(np.ascontiguousarray(frame.depth).tobytes())])

        def touch(pixels: np.ndarray) -> np.ndarray:
            out = ground_truth_touch(frame, pixels)
            out[:, 2] += touch_noise_m(len(out), self.noise, rng).numpy()     # the trainer's draw of the same model
            return out
        return touch


def make_world(name: str, cfgs, raw_noise: dict):
    """The touch sensor of one world (see the module docstring)."""
    if name == "ideal":
        return GroundTruthWorld()
    if name == "reach":
        return ReachWorld(cfgs)
    if name == "reach_bias":
        return ReachWorld(cfgs, dict(raw_noise, std_m=0.0, slip_probability=0.0))
    if name == "reach_spread":
        return ReachWorld(cfgs, dict(raw_noise, bias_m=0.0))
    if name == "reach_noise":
        return ReachWorld(cfgs, raw_noise)
    if name == "arm_raw":
        return ArmWorld(tuple(c.replace(**{"sensor.depth_offset_m": 0.0}) for c in cfgs))
    if name == "arm":
        return ArmWorld(cfgs)
    raise SystemExit(f"unknown world '{name}' (choose from {', '.join(WORLDS)})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100008", help="validation scene seeds lo:hi (default 100000:100008)")
    p.add_argument("--strategies", default="random,spaced_random")
    p.add_argument("--worlds", default=",".join(WORLDS))
    p.add_argument("--retries", type=int, default=2, help="re-plans per iteration for the arm worlds (default 2)")
    p.add_argument("--planner-option", metavar="S.OPT=VALUE", type=planner_option, action="append", default=[],
                   help="a planner option over the arm-touch ones, e.g. lookahead.candidates=32 (repeatable)")
    p.add_argument("--json", type=Path, default=None, help="write the per-scene metrics of every world and strategy")
    p.add_argument("--weights", default=None, help="ensemble directory or shipped name (default: $PROBEMDE_WEIGHTS, "
                   "else bench.validation.ARM_STUDY_WEIGHTS, the 64x64 noise_aware its figures were measured with)")
    args = p.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    seeds, strategies = list(range(lo, hi)), args.strategies.split(",")
    worlds = args.worlds.split(",")
    cfgs = load_arm_configs()
    offset = cfgs[0].sensor.depth_offset_m
    noise = load_touch_noise("touch_noise.yaml")
    raw_noise = dict(noise, bias_m=float(noise["bias_m"]) + offset)
    ensemble = Ensemble.load(arm_study_weights(args.weights))
    print(f"{len(seeds)} validation scenes {lo}-{hi - 1}, {ensemble.resolution[0]}x{ensemble.resolution[1]}, "
          f"{platform.machine()} CPU, {datetime.date.today().isoformat()}; raw touch noise: bias "
          f"{1e3 * raw_noise['bias_m']:.3f} mm, spread {1e3 * raw_noise['std_m']:.3f} mm, slips "
          f"{100 * raw_noise['slip_probability']:.1f} %; sensor depth offset {1e3 * offset:.3f} mm")
    print("| world | strategy | AbsRel 0 → end | change | RMSE mm 0 → end | contacts | s |")
    print("|---|---|---:|---:|---:|---:|---:|")
    given: dict[str, dict] = {}
    for strategy, option, value in args.planner_option:
        given.setdefault(strategy, {})[option] = value
    per_scene: dict[str, dict[str, list]] = {}
    for name in worlds:
        world = make_world(name, cfgs, raw_noise)
        t0 = time.perf_counter()
        options = {k: dict(v) for k, v in given.items()} if name == "ideal" else with_arm_touch_options(given,
                                                                                                       strategies)
        res = bm.run_benchmark(ensemble, seeds, strategies=strategies, world=world, split="val",
                               retries=args.retries if name.startswith("arm") else 0, planner_config=options)
        wall = time.perf_counter() - t0
        for n in strategies:
            runs = [s.runs[n] for s in res.scenes]
            a0, a1 = (np.mean([r.metrics[i]["abs_rel"] for r in runs]) for i in (0, -1))
            r0, r1 = (1e3 * np.mean([r.metrics[i]["rmse"] for r in runs]) for i in (0, -1))
            contacts = np.mean([r.contacts[-1] for r in runs])
            print(f"| {name} | {n} | {a0:.4f} → {a1:.4f} | {100 * (a1 / a0 - 1):+.1f} % | {r0:.2f} → {r1:.2f} | "
                  f"{contacts:.1f} | {wall:.0f} |", flush=True)
        per_scene[name] = {n: [s.runs[n].metrics[-1] for s in res.scenes] for n in strategies}
    for name in worlds:
        first = strategies[0]
        for n in strategies[1:]:
            paired = paired_comparison(per_scene[name][n], per_scene[name][first])
            parts = []
            for key, label in (("abs_rel", "AbsRel"), ("rmse", "RMSE")):
                base = np.mean([m[key] for m in per_scene[name][first]])
                c = paired[key]
                p_t = "n/a" if c["p_ttest"] is None else f"{c['p_ttest']:.3f}"
                parts.append(f"{label} {100 * c['mean_difference'] / base:+.1f} % (p {p_t})")
            print(f"{name}: {n} - {first} at the end: {', '.join(parts)}")
    options = "".join(f" --planner-option {s}.{o}={json.dumps(v)}" for s, o, v in args.planner_option)
    command = (f"python -m bench.touch_gap --seeds {lo}:{hi} --strategies {args.strategies} --worlds {args.worlds} "
               f"--retries {args.retries}{options}" + (f" --weights {args.weights}" if args.weights else "")
               + (f" --json {args.json}" if args.json else ""))
    if args.json:
        args.json.write_text(json.dumps(json_clean({"seeds": seeds, "command": command, "per_scene": per_scene}),
                                        indent=1))
    print(f"reproduce: {command}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
