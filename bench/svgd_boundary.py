"""Where do SVGD probes land near the image border? Clamped SVGD against SVGD in logit (unconstrained)
coordinates, for ProbeMDE's density and for a flat one, on validation scenes only (never test scenes),
with the shipped ensemble and ground-truth touches.

    python -m bench.svgd_boundary [--seeds 100000:100024]

Prints, per planner, the share of probes in the outer two pixel rings (against that ring's share of the
image) and AbsRel / RMSE after 25 probes.
"""
from __future__ import annotations

import numpy as np

from probemde_core.planning.planners import make_planner
from bench.validation import run_validation, validation_seeds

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
    seeds = validation_seeds(__doc__, argv)
    planners = {label: make_planner("probemde", **kw) for label, kw in PLANNERS.items()}
    ens, runs = run_validation(planners, seeds)
    w, h = ens.resolution
    pixels = {k: [px for r in rs for px in r.pixels] for k, rs in runs.items()}
    final = {k: [r.metrics[-1] for r in rs] for k, rs in runs.items()}
    ring = 1.0 - (w - 2 * RING_PX) * (h - 2 * RING_PX) / (w * h)
    print(f"{len(seeds)} validation scenes at {w}x{h}, 25 probes, ground-truth touches; "
          f"the outer {RING_PX} pixel rings are {ring:.1%} of the image")
    for k in planners:
        share = border_share(np.concatenate(pixels[k]), w, h)
        print(f"{k:28s} probes on the border {share:6.1%}   AbsRel {np.mean([m['abs_rel'] for m in final[k]]):.4f}"
              f"   RMSE {np.mean([m['rmse'] for m in final[k]]) * 1e3:.3f} mm")
    print(f"reproduce: python -m bench.svgd_boundary --seeds {seeds.start}:{seeds.stop}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
