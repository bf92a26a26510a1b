"""Reachable share of the image for one arm and for both arms of the Virtuoso system, on validation scenes.

    python -m bench.reach [--seeds 100000:100020] [--resolution 64] [--no-predicted] [--no-body] [--json OUT]

Per scene (validation split, config/dataset.yaml), the share of the image's pixels whose ray an arm can trace to
the surface (arm.workspace.reachability_mask) for the right arm alone, the left arm alone and both (their union),
judged in the ground-truth depth and, unless --no-predicted, in the shipped ensemble's depth predicted from the
image alone (what a planner has before the first touch). Also: how often the arm a target is sent to
(assign_arms, given that depth map as the tissue) is one that reaches it in the true depth, over the pixels of the union
in the ground-truth depth and in the predicted depth (the targets a planner could choose). The tube-body check is in
force (a pixel counts only if the arm touches it with its body within the limit, arm/body.py) unless --no-body.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import time

import numpy as np

from probemde_core.evaluation import benchmark as bm
from probemde_core.arm.body import NO_BODY_CHECK, DepthMapTissue
from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.workspace import assign_arms, reachability_mask
from probemde_core.errors import ProbeMDEError
from probemde_core.io_utils import write_json
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene

SETS = ("right", "left", "both")


def scene_reach(seed: int, resolution: int, cfgs, ensemble=None, body: bool = True) -> dict:
    """Reachable shares (of all pixels) per arm set, in the true and the predicted depth, for one scene."""
    frame = render_frame(AirwayScene.from_seed(seed), resolution, resolution)
    depths = {"ground_truth": np.asarray(frame.depth, dtype=np.float64)}
    if ensemble is not None:
        depths["predicted"] = np.asarray(ensemble.predict(frame.rgb, np.zeros((0, 3)), gradient=False).depth,
                                         dtype=np.float64)
    out: dict = {"seed": int(seed)}
    truth = [reachability_mask(frame.camera, depths["ground_truth"], c, body=body) for c in cfgs]
    for source, depth in depths.items():
        masks = truth if source == "ground_truth" else [reachability_mask(frame.camera, depth, c, body=body)
                                                        for c in cfgs]
        union = masks[0] | masks[1]
        out[source] = {"right": float(masks[0].mean()), "left": float(masks[1].mean()), "both": float(union.mean()),
                       "overlap": float((masks[0] & masks[1]).mean())}
        v, u = np.nonzero(union)
        # what a planner's arm driver knows; --no-body: the reach before the tube-body check existed
        seen = DepthMapTissue(frame.camera, depth) if body else NO_BODY_CHECK
        k = assign_arms(frame.camera, np.stack([u, v], 1), cfgs, tissue=seen)
        reaches = np.stack([truth[0][v, u], truth[1][v, u]])
        ok = reaches[k, np.arange(len(u))]
        out[source]["assigned_reaches"] = float(ok.mean()) if len(u) else float("nan")
        out[source]["any_reaches"] = float(reaches.any(axis=0).mean()) if len(u) else float("nan")
        out[source]["to_left"] = float(k.mean()) if len(u) else float("nan")
    return out


def summarise(rows: list[dict], source: str) -> dict:
    """Mean, min and max over scenes of each share."""
    keys = ("right", "left", "both", "overlap", "assigned_reaches", "any_reaches", "to_left")
    vals = {k: np.array([r[source][k] for r in rows]) for k in keys}
    return {k: {"mean": float(np.nanmean(v)), "min": float(np.nanmin(v)), "max": float(np.nanmax(v))}
            for k, v in vals.items()}


def _cpu() -> str:
    """The CPU model (Linux /proc/cpuinfo), else what platform reports."""
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="100000:100020", help="validation seed range A:B (default 100000:100020)")
    ap.add_argument("--resolution", type=int, default=64, help="square image size (default: 64)")
    ap.add_argument("--no-predicted", action="store_true", help="skip the ensemble's predicted depth")
    ap.add_argument("--no-body", action="store_true", help="leave out the tube-body check (the reach before it)")
    ap.add_argument("--json", default=None, help="also write per-scene shares and the summary as JSON")
    args = ap.parse_args(argv)
    try:
        lo, hi = (int(x) for x in args.seeds.split(":"))
        seeds = range(lo, hi)
        bm.check_seeds(seeds, "val")
    except ValueError:
        ap.error(f"--seeds expects A:B, got '{args.seeds}'")
    except ProbeMDEError as exc:
        ap.error(str(exc))
    t0 = time.perf_counter()
    cfgs = load_arm_configs()
    ensemble = None
    if not args.no_predicted:
        from bench.validation import STUDY_WEIGHTS
        from probemde_core.model.ensemble import Ensemble

        ensemble = Ensemble.load(STUDY_WEIGHTS)
        if tuple(ensemble.resolution) != (args.resolution, args.resolution):
            ap.error(f"the shipped '{STUDY_WEIGHTS}' ensemble predicts at {ensemble.resolution}; use --resolution "
                     f"{ensemble.resolution[0]} or --no-predicted")
    rows = []
    for seed in seeds:
        rows.append(scene_reach(seed, args.resolution, cfgs, ensemble, body=not args.no_body))
        r = rows[-1]["ground_truth"]
        print(f"scene {seed}: right {100 * r['right']:.1f}%  left {100 * r['left']:.1f}%  both {100 * r['both']:.1f}%",
              flush=True)
    sources = ["ground_truth"] + ([] if ensemble is None else ["predicted"])
    summary = {s: summarise(rows, s) for s in sources}
    print(f"\nmachine: {_cpu()}, {os.cpu_count()} cores; {datetime.date.today().isoformat()}; "
          f"{len(rows)} validation scenes ({lo}-{hi - 1}) at {args.resolution}x{args.resolution}, "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("Reachable share of the image (% of all pixels; mean over scenes, min-max):\n")
    print("| arms | " + " | ".join(f"{s.replace('_', ' ')} depth" for s in sources) + " |")
    print("| --- |" + " --- |" * len(sources))
    for k in (*SETS, "overlap"):
        label = {"right": "right only", "left": "left only", "both": "both (union)",
                 "overlap": "(reached by both arms)"}[k]
        cells = [f"{100 * summary[s][k]['mean']:.1f}% ({100 * summary[s][k]['min']:.1f}-"
                 f"{100 * summary[s][k]['max']:.1f}%)" for s in sources]
        print(f"| {label} | " + " | ".join(cells) + " |")
    for s in sources:
        a, anyr, left = summary[s]["assigned_reaches"], summary[s]["any_reaches"], summary[s]["to_left"]
        print(f"\npixels of the union in the {s.replace('_', ' ')} depth: in the true depth the arm assign_arms sends "
              f"them to reaches {100 * a['mean']:.1f}% (min {100 * a['min']:.1f}%), some arm reaches "
              f"{100 * anyr['mean']:.1f}%; {100 * left['mean']:.0f}% go to the left arm")
    if args.json:
        write_json(args.json, {"config": vars(args), "scenes": rows, "summary": summary})
    print(f"\nreproduce: python -m bench.reach --seeds {args.seeds} --resolution {args.resolution}"
          + (" --no-predicted" if args.no_predicted else "") + (" --no-body" if args.no_body else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
