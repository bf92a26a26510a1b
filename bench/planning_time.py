"""Planning time per iteration (5 picks) of ProbeMDE and the look-ahead variants, interleaved in one run on
validation scenes (never test scenes), shipped ensemble at its resolution; the sparse set grows by 5
spaced-random ground-truth touches per iteration, as in a session.

    python -m bench.planning_time [--seeds 100000:100005]
"""
from __future__ import annotations

import time

import numpy as np

from bench.validation import STUDY_WEIGHTS, validation_seeds
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning import make_planner
from probemde_core.sensing.ground_truth import GroundTruthSensor

#: label -> (planner, options)
VARIANTS = {
    "probemde": ("probemde", {}),
    "lookahead mean, 16 (default)": ("lookahead", {}),
    "lookahead mean, 16, rescore=4": ("lookahead", {"rescore": 4}),
    "lookahead mean, 8": ("lookahead", {"candidates": 8}),
    "lookahead mean, 32": ("lookahead", {"candidates": 32}),
    "lookahead mean, 16, u_free": ("lookahead", {"objective": "u_free"}),
    "lookahead members, 8": ("lookahead", {"hallucination": "members", "candidates": 8}),
    "lookahead members, 24": ("lookahead", {"hallucination": "members", "candidates": 24}),
}


def main(argv: list[str] | None = None) -> int:
    seeds = validation_seeds(__doc__, argv, default="100000:100005")
    ens, world = Ensemble.load(STUDY_WEIGHTS), GroundTruthSensor()
    w, h = ens.resolution
    planners = {k: make_planner(name, **opts) for k, (name, opts) in VARIANTS.items()}
    for p in planners.values():
        if p.predicts_itself:
            p.bind(ens)
    times: dict[str, list[float]] = {k: [] for k in VARIANTS}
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
    print(f"{len(seeds)} validation scenes x 5 iterations at {w}x{h}, planning time per iteration of 5 picks")
    for k, t in times.items():
        print(f"{k:32s} median {1e3 * np.median(t):7.1f} ms   p95 {1e3 * np.percentile(t, 95):7.1f} ms   "
              f"x{np.median(t) / base:5.1f} of probemde")
    print(f"reproduce: python -m bench.planning_time --seeds {seeds.start}:{seeds.stop}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
