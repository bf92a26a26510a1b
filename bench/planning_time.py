"""Planning time per iteration (5 picks) of ProbeMDE and the look-ahead variants, interleaved in one run on
validation scenes (never test scenes); the sparse set grows by 5 spaced-random ground-truth touches per
iteration, as in a session. ``--size`` runs the ensemble's networks on another grid (the scene rendered at it):
a timing of that resolution's cost, not a model trained for it. Variants whose ensemble has no look-ahead
surrogate are left out.

    python -m bench.planning_time [--seeds 100000:100005] [--weights cpu] [--size 256x256] [--only 'scores|surrogate, 16 ']
"""
from __future__ import annotations

import argparse
import re
import time

import numpy as np

from bench.validation import STUDY_WEIGHTS, validation_parser, validation_seeds
from probemde_core.errors import ProbeMDEError
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning import make_planner
from probemde_core.sensing.ground_truth import GroundTruthSensor

#: label -> (planner, options)
VARIANTS = {
    "probemde": ("probemde", {}),
    "lookahead mean, 16 (the ensemble scores)": ("lookahead", {"scorer": "ensemble"}),
    "lookahead mean, 16, rescore=4": ("lookahead", {"rescore": 4}),
    "lookahead mean, 8": ("lookahead", {"candidates": 8, "scorer": "ensemble"}),
    "lookahead mean, 32": ("lookahead", {"candidates": 32, "scorer": "ensemble"}),
    "lookahead mean, 16, u_free": ("lookahead", {"objective": "u_free"}),
    "lookahead members, 8": ("lookahead", {"hallucination": "members", "candidates": 8}),
    "lookahead members, 24": ("lookahead", {"hallucination": "members", "candidates": 24}),
    "lookahead surrogate, 16 (default where shipped)": ("lookahead", {"scorer": "surrogate"}),
    "lookahead surrogate, 256": ("lookahead", {"scorer": "surrogate", "candidates": 256}),
}


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got '{text}'") from None
    return w, h


def main(argv: list[str] | None = None) -> int:
    ap = validation_parser(__doc__, default="100000:100005")
    ap.add_argument("--weights", default=STUDY_WEIGHTS, help=f"the ensemble (default: {STUDY_WEIGHTS})")
    ap.add_argument("--size", type=_size, default=None, metavar="WxH",
                    help="run the networks on this grid (default: the ensemble's own)")
    ap.add_argument("--only", default=None, metavar="REGEX",
                    help="only the variants whose label this regular expression finds (and probemde)")
    args = ap.parse_args(argv)
    seeds = validation_seeds(ap, args)
    wanted = None if args.only is None else re.compile(args.only)
    ens, world = Ensemble.load(args.weights), GroundTruthSensor()
    if args.size is not None:
        ens._resolution = args.size               # fully convolutional: the same networks on a larger grid
    w, h = ens.resolution
    planners = {}
    for k, (name, opts) in VARIANTS.items():
        if wanted is not None and k != "probemde" and not wanted.search(k):
            continue
        planner = make_planner(name, **opts)
        try:
            planners[k] = planner.bind(ens) if planner.predicts_itself else planner
        except ProbeMDEError:                      # e.g. no surrogate beside this ensemble
            continue
    times: dict[str, list[float]] = {k: [] for k in planners}
    for seed in seeds:
        frame = world.render(seed, w, h)
        allowed = world.allowed(frame)
        measured, points = np.zeros((h, w), dtype=bool), np.zeros((0, 3))
        spacer, rng = make_planner("spaced_random"), np.random.default_rng(seed)
        for it in range(5):
            pred = ens.predict(frame.rgb, points)
            for k, planner in planners.items():
                t0 = time.perf_counter()
                planner.select(pred, measured, 5, np.random.default_rng(it), mask=allowed)
                times[k].append(time.perf_counter() - t0)
            px = spacer.select(pred, measured, 5, rng, mask=allowed)
            measured[px[:, 1], px[:, 0]] = True
            points = np.vstack([points, np.column_stack([px, frame.depth[px[:, 1], px[:, 0]]])])
    base = float(np.median(times["probemde"]))
    print(f"{len(seeds)} validation scenes x 5 iterations at {w}x{h} (ensemble {args.weights}, precision "
          f"{ens.precision}), planning time per iteration of 5 picks")
    for k, t in times.items():
        print(f"{k:48s} median {1e3 * np.median(t):7.1f} ms   p95 {1e3 * np.percentile(t, 95):7.1f} ms   "
              f"x{np.median(t) / base:5.1f} of probemde")
    extra = (f" --size {w}x{h}" if args.size is not None else "") + (f" --only '{args.only}'" if args.only else "")
    print(f"reproduce: python -m bench.planning_time --seeds {seeds.start}:{seeds.stop} --weights {args.weights}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
