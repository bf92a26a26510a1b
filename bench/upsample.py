"""Depth at the camera's resolution: RGB-guided (joint bilateral) upsampling against plain bilinear.

The shipped 64x64 `cpu` ensemble predicts from a camera image rendered at --size
(default 256x256); its depth is brought to the camera's grid both ways and scored against the simulated ground
truth at that size, over all valid pixels and within 2 px of a depth discontinuity (adjacent gt depths differing
by > 5 %, or a valid pixel next to an invalid one), with 0 and 25 random ground-truth touches. Paired across scenes.
Also the time of one upsampling at common camera sizes. ``--native DIR`` adds an ensemble that predicts at the
camera's size itself (e.g. the 128x128 standard profile, with --size 128): is a finer network better than
upsampling the 64x64 one? ``--weights DIR`` replaces `cpu` as the upsampled ensemble.

    python -m bench.upsample [--seeds A:B] [--size N] [--native DIR] [--weights DIR]
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch
from scipy import ndimage, stats

from probemde_core.model.ensemble import Ensemble
from probemde_core.metrics import depth_metrics, valid_ground_truth
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_core.model.sparse import random_indices
from probemde_core.evaluation.stats import mean_ci95
from probemde_core.model.upsample import bilinear_upsample, guided_upsample

TOUCHES = (0, 25)
METHODS = ("bilinear", "guided")
KEYS = ("abs_rel", "rmse")


def edge_band(gt: np.ndarray, width_px: int = 2) -> np.ndarray:
    """Valid pixels within ``width_px`` of a depth discontinuity of ``gt`` (a > 5 % jump, or the valid area's edge)."""
    valid = valid_ground_truth(gt)
    log = np.where(valid, np.log(np.where(valid, gt, 1.0)), np.nan)
    edge = np.zeros_like(valid)
    for axis in (0, 1):
        a, b = [slice(None)] * 2, [slice(None)] * 2
        a[axis], b[axis] = slice(1, None), slice(None, -1)
        jump = ~(np.abs(log[tuple(a)] - log[tuple(b)]) <= np.log(1.05))      # NaN (invalid neighbour) counts
        edge[tuple(a)] |= jump
        edge[tuple(b)] |= jump
    return ndimage.binary_dilation(edge, iterations=width_px) & valid


def _scores(depth: np.ndarray, gt: np.ndarray, band: np.ndarray) -> dict[str, float]:
    whole, near = depth_metrics(depth, gt), depth_metrics(depth, gt, band)
    return {**{k: whole[k] for k in KEYS}, **{f"edge_{k}": near[k] for k in KEYS}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100030", help="half-open range of scene seeds (default: validation)")
    p.add_argument("--size", type=int, default=256, help="camera image size N (NxN, default: 256)")
    p.add_argument("--native", metavar="DIR", default=None,
                   help="also an ensemble that predicts at the camera's size (its resolution must be NxN)")
    p.add_argument("--weights", metavar="DIR", default="cpu",
                   help="the ensemble that is upsampled (default: cpu, the shipped 64x64 one)")
    args = p.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    ens = Ensemble.load(args.weights)
    native = Ensemble.load(args.native) if args.native else None
    if native is not None and native.resolution != (args.size, args.size):
        p.error(f"--native ensemble is {native.resolution[0]}x{native.resolution[1]}, not {args.size}x{args.size}")
    methods = METHODS + (("native",) if native is not None else ())
    size = args.size
    per = {(n, m): [] for n in TOUCHES for m in methods}
    for seed in range(lo, hi):
        frame = render_frame(AirwayScene.from_seed(seed), size, size)
        gt = frame.depth
        band = edge_band(gt)
        for n in TOUCHES:
            flat = random_indices(gt, n, np.random.default_rng([seed, n]))
            v, u = np.divmod(flat, size)
            pred = ens.predict(frame.rgb, np.stack([u, v, gt.reshape(-1)[flat]], 1), gradient=False)
            maps = {"depth": pred.depth}
            per[(n, "bilinear")].append(_scores(bilinear_upsample(maps, (size, size))["depth"], gt, band))
            per[(n, "guided")].append(_scores(guided_upsample(maps, frame.rgb, (size, size))["depth"], gt, band))
            if native is not None:
                own = native.predict(frame.rgb, np.stack([u, v, gt.reshape(-1)[flat]], 1), gradient=False)
                per[(n, "native")].append(_scores(own.depth, gt, band))
    print(f"{hi - lo} scenes ({args.seeds}), camera {size}x{size}, ensemble {ens.resolution[0]}x{ens.resolution[1]}")
    pairs = [("guided", "bilinear")] + ([("native", "guided")] if native is not None else [])
    for ours, theirs in pairs:
        print(f"\n| touches | measure | {theirs} | {ours} | {ours} - {theirs} (paired) | p (t-test) |")
        print("|---:|---|---:|---:|---:|---:|")
        for n in TOUCHES:
            for k in ("abs_rel", "edge_abs_rel", "rmse", "edge_rmse"):
                a = np.array([s[k] for s in per[(n, theirs)]])
                b = np.array([s[k] for s in per[(n, ours)]])
                scale = 1e3 if "rmse" in k else 1.0
                ma, ca = mean_ci95(a * scale)
                mb, cb = mean_ci95(b * scale)
                md, cd = mean_ci95((b - a) * scale)
                pv = stats.ttest_rel(b, a).pvalue
                unit = " (mm)" if "rmse" in k else ""
                print(f"| {n} | {k}{unit} | {ma:.4f} ± {ca:.4f} | {mb:.4f} ± {cb:.4f} | {md:+.4f} ± {cd:.4f} "
                      f"({(mb / ma - 1) * 100:+.1f} %) | {pv:.3g} |")
    frame = render_frame(AirwayScene.from_seed(lo), 64, 64)
    pred = ens.predict(frame.rgb, (), gradient=False)
    print(f"\ntime of one guided upsampling of depth + variance ({platform.processor() or platform.machine()}, "
          f"{torch.get_num_threads()} torch threads):")
    for w, h in ((256, 256), (640, 480), (1280, 1024)):
        rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
        maps = {"depth": pred.depth, "variance": pred.variance}
        guided_upsample(maps, rgb, (w, h))
        t0 = time.perf_counter()
        for _ in range(3):
            guided_upsample(maps, rgb, (w, h))
        print(f"  {w}x{h}: {(time.perf_counter() - t0) / 3 * 1e3:.0f} ms")
    print(f"reproduce: python -m bench.upsample --seeds {args.seeds} --size {size}"
          + (f" --weights {args.weights}" if args.weights != "cpu" else "")
          + (f" --native {args.native}" if args.native else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
