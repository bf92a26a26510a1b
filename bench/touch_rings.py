"""Where do a planner's exact touches make the map worse? Validation scenes only.

Per scene: the planner's 5 x 5 exact touches as the benchmark makes them; each pixel's AbsRel change against no
touches, summed by its distance to the nearest touch, so the rings' shares add up to the image's AbsRel change. Mean
per ring over the scenes, with its area.

    python -m bench.touch_rings [--seeds 100000:100010] [--weights standard] [--strategy greedy_variance]
        [--without-correction]
"""
from __future__ import annotations

import numpy as np

from bench.validation import validation_parser, validation_seeds

#: ring edges in pixels of the ensemble's grid
RINGS_PX = (0, 3, 6, 10, 20, 40, np.inf)


def ring_shares(before_m: np.ndarray, after_m: np.ndarray, gt_m: np.ndarray,
                touches_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each ring's share (len(RINGS_PX) - 1) of the AbsRel change after - before over the valid pixels of ``gt_m``,
    a pixel's ring its distance to the nearest of ``touches_uv`` (n, 2), and its share of those pixels."""
    h, w = gt_m.shape
    v, u = np.mgrid[0:h, 0:w]
    d = np.sqrt(((u[..., None] - touches_uv[:, 0]) ** 2 + (v[..., None] - touches_uv[:, 1]) ** 2).min(-1))
    valid = np.isfinite(gt_m) & (gt_m > 0)
    change = np.where(valid, (np.abs(after_m - gt_m) - np.abs(before_m - gt_m)) / np.where(valid, gt_m, 1.0), 0.0)
    ring = np.digitize(d, RINGS_PX[1:-1])
    n = len(RINGS_PX) - 1
    return (np.bincount(ring[valid], weights=change[valid], minlength=n) / valid.sum(),
            np.bincount(ring[valid], minlength=n) / valid.sum())


def main(argv: list[str] | None = None) -> int:
    from probemde_core.evaluation.benchmark import run_scene
    from probemde_core.model.ensemble import Ensemble
    from probemde_core.errors import ProbeMDEError
    from probemde_core.planning import make_planner

    ap = validation_parser(__doc__, default="100000:100010")
    ap.add_argument("--weights", default="standard", help="the ensemble (default: standard)")
    ap.add_argument("--strategy", default="greedy_variance", help="the planner (default: greedy_variance)")
    ap.add_argument("--without-correction", action="store_true",
                    help="the ensemble without its index's touch correction (model.touch_correction)")
    args = ap.parse_args(argv)
    seeds = validation_seeds(ap, args)
    ensemble = Ensemble.load(args.weights, touch_correction=False if args.without_correction else None)
    try:
        planner = make_planner(args.strategy)
    except ProbeMDEError as exc:                # an unknown name: the registry's message
        ap.error(f"--strategy: {exc}")
    shares, areas, totals = [], [], []
    for seed in seeds:
        run = run_scene(ensemble, seed, {args.strategy: planner}, 5, 5, keep_arrays=True)
        gt = run.depth_gt.astype(np.float64)
        r = run.runs[args.strategy]
        before, after = r.predictions[0].depth.astype(np.float64), r.predictions[-1].depth.astype(np.float64)
        share, area = ring_shares(before, after, gt, r.sparse_points[:, :2])
        shares.append(share)
        areas.append(area)
        totals.append(float(shares[-1].sum()))
        print(f"scene {seed}: AbsRel change {totals[-1]:+.4f}", flush=True)
    what = f"{args.weights}{', without its touch correction' if args.without_correction else ''}"
    print(f"\n{args.strategy}'s 25 exact touches, {len(seeds)} validation scenes ({what}, precision "
          f"{ensemble.precision}): the AbsRel change {np.mean(totals):+.4f} by distance to the nearest touch\n")
    print("| ring [px] | share of the AbsRel change | area |")
    print("| --- | ---: | ---: |")
    for i, (a, b) in enumerate(zip(RINGS_PX[:-1], RINGS_PX[1:])):
        print(f"| {a:g}–{b:g} | {np.mean([s[i] for s in shares]):+.4f} | {np.mean([s[i] for s in areas]):.2f} |")
    print(f"\nreproduce: python -m bench.touch_rings --seeds {seeds.start}:{seeds.stop} --weights {args.weights} "
          f"--strategy {args.strategy}{' --without-correction' if args.without_correction else ''}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
