"""Which part of U ranks the errors, and how far a ranking can go: Spearman(std, |error|) of the total U, the
members' spread (epistemic), their predicted variance (aleatoric), the predicted depth alone (a std that only
grows with depth), and the ceiling a perfectly calibrated Gaussian with the same std map would reach if its
pixel errors were independent (|error| = std * |z|, z ~ N(0, 1) drawn here), on validation scenes with 0 and 25
random ground-truth touches. The ceiling is about s / sqrt(s^2 + pi^2 / 8) for s = the within-scene standard
deviation of ln std, also printed: a calibrated U can rank errors only as far as its map varies. With
``--extras``, three cues a std map might be missing, each mixed in at a few weights c (c = 0 is the std itself):
the disagreement with a horizontally flipped prediction (U + c (depth - flipped depth)^2 / 4), the predicted
depth's edges (U + c |grad depth|^2, over a 3x3 neighbourhood), and the distance d in pixels to the nearest touch
(std x (1 + d)^c, 25 touches only).

    python -m bench.uncertainty_parts [--seeds A:B] [--weights DIR] [--extras]
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy import ndimage, stats

from probemde_core.model.ensemble import Ensemble
from probemde_core.metrics import valid_ground_truth
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_core.model.sparse import random_indices

TOUCHES = (0, 25)
PARTS = ("total", "epistemic", "aleatoric", "depth alone", "calibrated ceiling")
#: the --extras cues and the weights c each is mixed in at
EXTRAS = {"flip disagreement": (0.5, 1.0, 2.0, 4.0), "depth edges": (0.1, 0.3, 1.0),
          "distance to touch": (0.1, 0.2, 0.4)}


def _extras(ens, frame, points, pred, ok) -> dict[tuple[str, float], float]:
    """Spearman(std with one cue mixed in at weight c, |error|) for every cue and weight of EXTRAS."""
    err = np.abs(pred.depth - frame.depth)[ok]
    w = pred.depth.shape[1]
    flipped = points.copy()
    flipped[:, 0] = (w - 1) - flipped[:, 0]
    other = ens.predict(np.ascontiguousarray(frame.rgb[:, ::-1]), flipped, gradient=False).depth[:, ::-1]
    depth = pred.depth.astype(np.float64)
    edges = ndimage.maximum_filter(np.hypot(ndimage.sobel(depth, 0), ndimage.sobel(depth, 1)) / 8, 3)
    untouched = np.ones(depth.shape, dtype=bool)
    untouched[points[:, 1].astype(int), points[:, 0].astype(int)] = False
    distance = ndimage.distance_transform_edt(untouched) if len(points) else None
    out = {}
    for name, weights in EXTRAS.items():
        for c in weights:
            if name == "flip disagreement":
                score = pred.variance + c * (depth - other) ** 2 / 4
            elif name == "depth edges":
                score = pred.variance + c * edges ** 2
            elif distance is not None:
                score = pred.variance * (1 + distance) ** (2 * c)
            else:
                continue
            out[(name, c)] = stats.spearmanr(score[ok], err).statistic
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100030", help="half-open range of validation scene seeds")
    p.add_argument("--weights", default=None, help="ensemble directory or shipped name (default: the default)")
    p.add_argument("--extras", action="store_true", help="also the cues a std map might be missing (docstring)")
    args = p.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    ens = Ensemble.load(args.weights)
    w, h = ens.resolution
    rho = {part: {n: [] for n in TOUCHES} for part in PARTS}
    spread = {n: [] for n in TOUCHES}
    extras: dict[int, dict[tuple[str, float], list[float]]] = {n: {} for n in TOUCHES}
    for seed in range(lo, hi):
        frame = render_frame(AirwayScene.from_seed(seed), w, h)
        gt = frame.depth
        ok = valid_ground_truth(gt)
        for n in TOUCHES:
            flat = random_indices(gt, n, np.random.default_rng([seed, n]))
            v, u = np.divmod(flat, w)
            points = np.stack([u, v, gt.reshape(-1)[flat]], 1).astype(np.float64)
            pred = ens.predict(frame.rgb, points, gradient=False)
            if args.extras:
                for key, rho_k in _extras(ens, frame, points, pred, ok).items():
                    extras[n].setdefault(key, []).append(rho_k)
            err = np.abs(pred.depth - gt)[ok]
            std = np.sqrt(pred.variance[ok])
            ranked = {"total": std, "epistemic": np.sqrt(pred.epistemic_variance[ok]),
                      "aleatoric": np.sqrt(pred.aleatoric_variance[ok]), "depth alone": pred.depth[ok]}
            for part, score in ranked.items():
                rho[part][n].append(stats.spearmanr(score, err).statistic)
            z = np.random.default_rng([seed, n, 1]).standard_normal(std.size)
            rho["calibrated ceiling"][n].append(stats.spearmanr(std, std * np.abs(z)).statistic)
            spread[n].append(float(np.std(np.log(std))))
    for part, by_n in rho.items():
        print(f"{part:19s} " + "  ".join(f"{n} touches: {np.mean(v):.3f}" for n, v in by_n.items()))
    print(f"{'sd of ln std':19s} " + "  ".join(f"{n} touches: {np.mean(v):.3f}" for n, v in spread.items())
          + f"   (a calibrated ceiling of 0.5 needs {np.sqrt(np.pi ** 2 / 8 / 3):.2f})")
    for name, weights in EXTRAS.items() if args.extras else ():
        for c in weights:
            print(f"{name + f' c={c}':19s} " + "  ".join(f"{n} touches: {np.mean(extras[n][(name, c)]):.3f}"
                                                         for n in TOUCHES if (name, c) in extras[n]))
    print(f"reproduce: python -m bench.uncertainty_parts --seeds {args.seeds}"
          + (f" --weights {args.weights}" if args.weights else "") + (" --extras" if args.extras else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
