"""Does the paper's gradient predict what a touch does to U_total? On validation scenes only (never test
scenes), with the shipped ensemble and no touches yet: for spaced candidate pixels, the actual change of
U_total after a hallucinated touch at the predicted depth (one batched forward pass) against the first-order
prediction from dU_total/dS taken at S = -1, g(c) * (S_touch(c) - (-1)), and from the gradient taken at a
hallucinated S (every valid pixel touched at its predicted depth), the linearisation at the other end.

    python -m bench.gradient_effect [--seeds 100000:100024] [--candidates 32]

Prints, over all candidates of all scenes: the share whose actual change has the predicted sign, the share of
touches that lower U_total at all, and the Spearman correlation of predicted with actual change (per scene,
mean +/- 95 % CI), plus the same for the ensemble variance at the candidate (the Stein/greedy variance score).
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy import stats

from bench.validation import STUDY_WEIGHTS, validation_seeds
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning.base import _away_from, _distance_px, spaced_indices
from probemde_core.model.sparse import encode_depth
from probemde_core.evaluation.stats import mean_ci95
from probemde_core.sensing.touch_sensor import GroundTruthWorld, valid_depth


def candidates(valid: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 2) spaced random pixels (u, v) among valid ones (spaced_random's rule, radius 0.15)."""
    radius_px = 0.15 * (max(valid.shape) - 1)
    distance, avail = _distance_px(np.zeros_like(valid)), valid.copy()
    out = np.empty((count, 2), dtype=np.int64)
    for i in range(count):
        idx = spaced_indices(avail, distance, radius_px)
        k = int(rng.choice(idx))
        out[i] = (k % valid.shape[1], k // valid.shape[1])
        avail[out[i, 1], out[i, 0]] = False
        distance = _away_from(distance, out[i])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--candidates", type=int, default=32)
    known, rest = ap.parse_known_args(argv)
    seeds = validation_seeds(__doc__, rest)
    ens, world = Ensemble.load(STUDY_WEIGHTS), GroundTruthWorld()
    w, h = ens.resolution
    sign_ok, lowered, rho_grad, rho_var, sign_h, rho_h = [], [], [], [], [], []
    for seed in seeds:
        frame = world.render(seed, w, h)
        pred = ens.predict(frame.rgb, np.zeros((0, 3)))
        px = candidates(valid_depth(frame), known.candidates, np.random.default_rng(seed))
        d = pred.depth[px[:, 1], px[:, 0]].astype(np.float64)
        touches = [np.array([[u, v, z]]) for (u, v), z in zip(px.astype(np.float64), d)]
        after = ens.predict_batch([frame.rgb] * len(px), touches, gradient=False)
        actual = np.array([p.u_total for p in after]) - pred.u_total
        step = encode_depth(d, ens.encoding) + 1.0
        predicted = pred.gradient[px[:, 1], px[:, 0]] * step
        vv, uu = np.nonzero(valid_depth(frame))
        full = np.column_stack([uu, vv, pred.depth[vv, uu]]).astype(np.float64)
        predicted_h = ens.predict(frame.rgb, full).gradient[px[:, 1], px[:, 0]] * step
        sign_h.append(np.mean(np.sign(predicted_h) == np.sign(actual)))
        rho_h.append(stats.spearmanr(predicted_h, actual).statistic)
        sign_ok.append(np.mean(np.sign(predicted) == np.sign(actual)))
        lowered.append(np.mean(actual < 0))
        rho_grad.append(stats.spearmanr(predicted, actual).statistic)
        rho_var.append(stats.spearmanr(-pred.variance[px[:, 1], px[:, 0]], actual).statistic)
    print(f"{len(seeds)} validation scenes, {known.candidates} candidates each, no touches yet, shipped ensemble")
    for name, vals in (("predicted sign right", sign_ok), ("touch lowers U_total", lowered),
                       ("Spearman(first-order dU, actual dU)", rho_grad),
                       ("hallucinated S: predicted sign right", sign_h),
                       ("hallucinated S: Spearman(first-order, actual)", rho_h),
                       ("Spearman(-variance at pixel, actual dU)", rho_var)):
        m, ci = mean_ci95(vals)
        print(f"{name:42s} {m:.3f} ± {ci:.3f}")
    print(f"reproduce: python -m bench.gradient_effect --seeds {seeds.start}:{seeds.stop} "
          f"--candidates {known.candidates}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
