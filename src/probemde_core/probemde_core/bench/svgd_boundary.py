"""Where do SVGD probes land near the image border? Clamped SVGD against SVGD in logit (unconstrained)
coordinates, for ProbeMDE's density and for a flat one, on validation scenes only (never test scenes),
with the shipped ensemble and ground-truth touches.

    python -m probemde_core.bench.svgd_boundary [--seeds 100000:100024]

Prints, per planner, the share of probes in the outer two pixel rings (against that ring's share of the
image) and AbsRel / RMSE after 25 probes.
"""
from __future__ import annotations

import argparse

import numpy as np

from .. import benchmark as bm
from ..ensemble import Ensemble
from ..planners import make_planner

RING_PX = 2

PLANNERS = {
    "probemde, clamp": dict(boundary="clamp", step_size=0.01),
    "probemde, logit (shipped)": dict(boundary="logit"),
    "flat density, clamp": dict(boundary="clamp", step_size=0.01, floor=1.0),
    "flat density, logit": dict(boundary="logit", floor=1.0),
}


def border_share(pixels: np.ndarray, width: int, height: int, ring_px: int = RING_PX) -> float:
    """Fraction of (u, v) pixels within ``ring_px`` of the image border."""
    u, v = pixels[:, 0], pixels[:, 1]
    near = (u < ring_px) | (v < ring_px) | (u >= width - ring_px) | (v >= height - ring_px)
    return float(near.mean()) if len(pixels) else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="100000:100024", help="validation seed range A:B (default 100000:100024)")
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    bm.check_seeds(range(lo, hi), "val")
    ens = Ensemble.load()
    w, h = ens.resolution
    planners = {label: make_planner("probemde", **kw) for label, kw in PLANNERS.items()}
    pixels = {k: [] for k in planners}
    final = {k: [] for k in planners}
    for seed in range(lo, hi):
        scene = bm.run_scene(ens, seed, planners, 5, 5)
        for k in planners:
            pixels[k].extend(scene.runs[k].pixels)
            final[k].append(scene.runs[k].metrics[-1])
    ring = 1.0 - (w - 2 * RING_PX) * (h - 2 * RING_PX) / (w * h)
    print(f"{hi - lo} validation scenes at {w}x{h}, 25 probes, ground-truth touches; "
          f"the outer {RING_PX} pixel rings are {ring:.1%} of the image")
    for k in planners:
        share = border_share(np.concatenate(pixels[k]), w, h)
        print(f"{k:28s} probes on the border {share:6.1%}   AbsRel {np.mean([m['abs_rel'] for m in final[k]]):.4f}"
              f"   RMSE {np.mean([m['rmse'] for m in final[k]]) * 1e3:.3f} mm")
    print(f"reproduce: python -m probemde_core.bench.svgd_boundary --seeds {args.seeds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
