"""How long the planners' reach mask (both arms, tube-body check) takes per prediction, with the seen tissue's
distances capped where no check needs them (arm.body.seen_tissue, today's path) against the earlier 5 mm cap,
in one run, and whether the two masks are equal.

    python -m bench.reach_mask_time [--seeds 100000:100010] [--resolutions 64,128] [--threads 1]

Per validation scene and resolution, the mask in the ground-truth depth and in the shipped arm ensemble's depth
predicted from the image alone; each configuration is timed once per depth map, alternating.
"""
from __future__ import annotations

import argparse
import datetime
import platform
import time

import numpy as np
import torch

from probemde_core.arm import workspace
from probemde_core.arm.body import DepthMapTissue
from probemde_core.arm.config import load_arm_configs
from probemde_core.ensemble import Ensemble, arm_touch_weights
from probemde_core.world import GroundTruthWorld

CAPPED = workspace.seen_tissue


def five_mm(camera, depth_m, _cfgs):
    """The tissue as the reach mask saw it before the cap (DepthMapTissue.FAR_M, 5 mm)."""
    return DepthMapTissue(camera, depth_m)


def timed_mask(tissue, camera, depth_m, cfgs) -> tuple[np.ndarray, float]:
    """(mask, seconds) of reachability_mask with the given tissue factory."""
    workspace.seen_tissue = tissue
    try:
        t = time.perf_counter()
        mask = workspace.reachability_mask(camera, depth_m, cfgs)
        return mask, time.perf_counter() - t
    finally:
        workspace.seen_tissue = CAPPED


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100010", help="validation scene seeds lo:hi (default 100000:100010)")
    p.add_argument("--resolutions", default="64,128", help="square image sizes (default 64,128)")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the prediction (default 1)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    lo, hi = (int(x) for x in a.seeds.split(":"))
    cfgs = load_arm_configs()
    ensemble = Ensemble.load(arm_touch_weights())
    print(f"{hi - lo} validation scenes {lo}-{hi - 1}, both arms, body check; "
          f"{platform.processor() or platform.machine()}, {datetime.date.today().isoformat()}")
    print("| resolution | depth | capped, median ms | 5 mm cap, median ms | ratio | masks equal |")
    print("|---|---|---:|---:|---:|---|")
    for res in (int(r) for r in a.resolutions.split(",")):
        rows: dict[str, list[tuple[float, float, bool]]] = {"ground truth": [], "predicted": []}
        for seed in range(lo, hi):
            frame = GroundTruthWorld().render(seed, res, res)
            predicted = ensemble.predict(np.asarray(frame.rgb), np.zeros((0, 3)), gradient=False).depth
            predicted = np.asarray(predicted, dtype=np.float64)
            if predicted.shape != (res, res):                       # the ensemble's own size: upsample nearest
                predicted = np.kron(predicted, np.ones((res // predicted.shape[0], res // predicted.shape[1])))
            for name, depth in (("ground truth", np.asarray(frame.depth, dtype=np.float64)), ("predicted", predicted)):
                new, t_new = timed_mask(CAPPED, frame.camera, depth, cfgs)
                old, t_old = timed_mask(five_mm, frame.camera, depth, cfgs)
                rows[name].append((t_new, t_old, bool(np.array_equal(new, old))))
        for name, r in rows.items():
            c = np.asarray([(x, y) for x, y, _ in r])
            new, old = np.median(c[:, 0]) * 1e3, np.median(c[:, 1]) * 1e3
            print(f"| {res}x{res} | {name} | {new:.0f} | {old:.0f} | {old / new:.2f}x | "
                  f"{sum(e for *_, e in r)} of {len(r)} |")
    print(f"command: python -m bench.reach_mask_time --seeds {a.seeds} --resolutions {a.resolutions} "
          f"--threads {a.threads}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
