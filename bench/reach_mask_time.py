"""How long the planners' reach mask (both arms, tube-body check) takes per prediction, in one run, and whether
the masks are equal: today's path (arm.workspace.reachability_mask: the seen tissue's distances capped where no
check needs them, each pixel's reachable run from a table per camera and arm) against the earlier paths: tracing
the runs again in every call, and that with the tissue searched out to 5 mm.

    python -m bench.reach_mask_time [--seeds 100000:100010] [--resolutions 64,128] [--threads 1]

Per validation scene and resolution, the mask in the ground-truth depth and in the shipped arm ensemble's depth
predicted from the image alone; each configuration is timed once per depth map, alternating. The run table is
built before the timings (the first mask of a camera pays for it once: a session's first plan, a benchmark's
first scene).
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
from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.model.ensemble import Ensemble
from probemde_core.sensing.ground_truth import GroundTruthSensor

from bench.validation import arm_study_weights


def traced_per_call(camera, depth_m, cfgs, five_mm: bool = False) -> np.ndarray:
    """reachability_mask as it was before the run table: each arm traces the rays of the pixels no earlier arm
    reaches, in every call; with ``five_mm`` the tissue is searched out to 5 mm (DepthMapTissue.FAR_M) as before
    the cap."""
    depth = np.asarray(depth_m, dtype=np.float64)
    dirs = workspace.pixel_rays(camera)
    t_s = depth.ravel() / dirs[:, 2]
    tissue = DepthMapTissue(camera, depth) if five_mm else workspace.seen_tissue(camera, depth, cfgs)
    out = np.zeros(len(dirs), dtype=bool)
    for c in cfgs:
        idx = np.nonzero(np.isfinite(t_s) & (t_s > 0) & (t_s <= c.probing.max_range_m) & ~out)[0]
        if len(idx):
            start, end = workspace.first_runs_m(c, dirs[idx])
            covered = workspace._covers(c, start, end, t_s[idx])
            hit = idx[covered]
            covered[covered] = workspace.body_clear(c, dirs[hit] * workspace._stop_range_m(c, t_s[hit])[:, None],
                                                    tissue)
            out[idx] = covered
    return out.reshape(camera.height, camera.width)


CONFIGS = {"today": lambda cam, d, cfgs: workspace.reachability_mask(cam, d, cfgs),
           "traced per call": traced_per_call,
           "traced, 5 mm": lambda cam, d, cfgs: traced_per_call(cam, d, cfgs, five_mm=True)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100010", help="validation scene seeds lo:hi (default 100000:100010)")
    p.add_argument("--resolutions", default="64,128", help="square image sizes (default 64,128)")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the prediction (default 1)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    lo, hi = (int(x) for x in a.seeds.split(":"))
    cfgs = load_arm_configs()
    ensemble = Ensemble.load(arm_study_weights())
    print(f"{hi - lo} validation scenes {lo}-{hi - 1}, both arms, body check; "
          f"{platform.processor() or platform.machine()}, {datetime.date.today().isoformat()}")
    print("| resolution | depth | today, median ms | traced per call, median ms | traced, 5 mm, median ms | "
          "ratios | masks equal |")
    print("|---|---|---:|---:|---:|---:|---|")
    for res in (int(r) for r in a.resolutions.split(",")):
        times: dict[str, dict[str, list[float]]] = {"ground truth": {}, "predicted": {}}
        equal = {"ground truth": 0, "predicted": 0}
        for seed in range(lo, hi):
            frame = GroundTruthSensor().render(seed, res, res)
            for c in cfgs:
                workspace.pixel_first_runs_m(frame.camera, c)              # the table, built once per camera
            predicted = ensemble.predict(np.asarray(frame.rgb), np.zeros((0, 3)), gradient=False).depth
            predicted = np.asarray(predicted, dtype=np.float64)
            if predicted.shape != (res, res):                       # the ensemble's own size: upsample nearest
                predicted = np.kron(predicted, np.ones((res // predicted.shape[0], res // predicted.shape[1])))
            for name, depth in (("ground truth", np.asarray(frame.depth, dtype=np.float64)), ("predicted", predicted)):
                masks = []
                for label, fn in CONFIGS.items():
                    t = time.perf_counter()
                    masks.append(fn(frame.camera, depth, cfgs))
                    times[name].setdefault(label, []).append(time.perf_counter() - t)
                equal[name] += all(np.array_equal(masks[0], m) for m in masks[1:])
        for name, per in times.items():
            med = {k: float(np.median(v)) * 1e3 for k, v in per.items()}
            t0, t1, t2 = med["today"], med["traced per call"], med["traced, 5 mm"]
            print(f"| {res}x{res} | {name} | {t0:,.0f} | {t1:,.0f} | {t2:,.0f} | {t1 / t0:.2f}x / {t2 / t0:.2f}x | "
                  f"{equal[name]} of {hi - lo} |")
    print(f"command: python -m bench.reach_mask_time --seeds {a.seeds} --resolutions {a.resolutions} "
          f"--threads {a.threads}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
