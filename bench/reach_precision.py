"""How often a pixel the arms reach in the *predicted* depth is reachable in the true depth, and what stricter
masks built from the ensemble's spread would give: the planners' mask decides where probes can fail.

    python -m bench.reach_precision [--seeds 100000:100020] [--touches 0] [--weights DIR]

Per validation scene at the ensemble's size, after ``--touches`` random ground-truth touches: the reach mask
(arm.workspace.reachability_mask, both arms, tube-body check) in the ground-truth depth (the truth) and, as a
planner could build it, in the ensemble mean (what the planners use today), in every member's depth (reachable in
all of them, or in any), and in the mean made shallower by k standard deviations (a wall nearer than predicted is
what stops the tube body). Prints each mask's share of the image, precision (share of its pixels truly reachable)
and recall (share of the true reach it keeps), pooled over the scenes.
"""
from __future__ import annotations

import argparse
import datetime
import platform

import numpy as np

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.workspace import reachability_mask
from probemde_core.model.ensemble import Ensemble
from probemde_core.sensing.touch_sensor import GroundTruthWorld

from bench.validation import arm_study_weights

SHALLOWER_STD = (0.5, 1.0)


def scene_masks(ensemble, seed: int, touches: int, cfgs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(true reach, {variant: mask from the prediction}) for one scene after ``touches`` random exact touches."""
    w, h = ensemble.resolution
    frame = GroundTruthWorld().render(seed, w, h)
    gt = np.asarray(frame.depth, dtype=np.float64)
    points = np.zeros((0, 3))
    if touches:
        valid = np.flatnonzero(np.isfinite(gt).ravel())
        v, u = np.unravel_index(np.random.default_rng(seed).choice(valid, touches, replace=False), gt.shape)
        points = np.stack([u, v, gt[v, u]], axis=1).astype(np.float64)
    p = ensemble.predict(np.asarray(frame.rgb), points, gradient=False)
    depth = np.asarray(p.depth, dtype=np.float64)
    std = np.sqrt(np.asarray(p.variance, dtype=np.float64))

    def mask(d: np.ndarray) -> np.ndarray:
        return reachability_mask(frame.camera, d, cfgs)

    members = [mask(np.asarray(m, dtype=np.float64)) for m in p.members]
    masks = {"mean (today's)": mask(depth), "all members": np.logical_and.reduce(members),
             "any member": np.logical_or.reduce(members)}
    masks["mean and all members"] = masks["mean (today's)"] & masks["all members"]
    for k in SHALLOWER_STD:
        masks[f"mean - {k} std"] = mask(depth - k * std)
        masks[f"mean and mean - {k} std"] = masks["mean (today's)"] & masks[f"mean - {k} std"]
    return mask(gt), masks


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100020", help="validation scene seeds lo:hi (default 100000:100020)")
    p.add_argument("--touches", type=int, default=0, help="random ground-truth touches first (default 0)")
    p.add_argument("--weights", default=None, help="ensemble (default: $PROBEMDE_WEIGHTS, "
                   "else bench.validation.ARM_STUDY_WEIGHTS)")
    a = p.parse_args(argv)
    lo, hi = (int(x) for x in a.seeds.split(":"))
    ensemble = Ensemble.load(arm_study_weights(a.weights))
    cfgs = load_arm_configs()
    counts: dict[str, list[tuple[int, int, int]]] = {}
    for seed in range(lo, hi):
        truth, masks = scene_masks(ensemble, seed, a.touches, cfgs)
        for name, m in masks.items():
            counts.setdefault(name, []).append((int(m.sum()), int((m & truth).sum()), int(truth.sum())))
    w, h = ensemble.resolution
    print(f"{hi - lo} validation scenes {lo}-{hi - 1}, {a.touches} random touches, {w}x{h}, both arms, body check; "
          f"{platform.machine()} CPU, {datetime.date.today().isoformat()}")
    print("| mask from the prediction | share of the image | precision | recall of the true reach |")
    print("|---|---:|---:|---:|")
    for name, rows in counts.items():
        c = np.asarray(rows, dtype=np.float64)
        print(f"| {name} | {100 * c[:, 0].mean() / (w * h):.1f} % "
              f"| {100 * c[:, 1].sum() / max(c[:, 0].sum(), 1):.1f} % "
              f"| {100 * c[:, 1].sum() / max(c[:, 2].sum(), 1):.1f} % |")
    print(f"command: python -m bench.reach_precision --seeds {a.seeds} --touches {a.touches}"
          + (f" --weights {a.weights}" if a.weights else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
