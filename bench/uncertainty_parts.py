"""Which part of U ranks the errors, and how far a ranking can go: Spearman(std, |error|) of the total U, the
members' spread (epistemic), their predicted variance (aleatoric), the predicted depth alone (a std that only
grows with depth), and the ceiling a perfectly calibrated Gaussian with the same std map would reach if its
pixel errors were independent (|error| = std * |z|, z ~ N(0, 1) drawn here), on validation scenes with 0 and 25
random ground-truth touches. The ceiling is about s / sqrt(s^2 + pi^2 / 8) for s = the within-scene standard
deviation of ln std, also printed: a calibrated U can rank errors only as far as its map varies.

    python -m bench.uncertainty_parts [--seeds A:B] [--weights DIR]
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy import stats

from probemde_core.ensemble import Ensemble
from probemde_core.metrics import valid_ground_truth
from probemde_core.render import render_frame
from probemde_core.scene import AirwayScene
from probemde_core.sparse import random_indices

TOUCHES = (0, 25)
PARTS = ("total", "epistemic", "aleatoric", "depth alone", "calibrated ceiling")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100030", help="half-open range of validation scene seeds")
    p.add_argument("--weights", default=None, help="ensemble directory or shipped name (default: the default)")
    args = p.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    ens = Ensemble.load(args.weights)
    w, h = ens.resolution
    rho = {part: {n: [] for n in TOUCHES} for part in PARTS}
    spread = {n: [] for n in TOUCHES}
    for seed in range(lo, hi):
        frame = render_frame(AirwayScene.from_seed(seed), w, h)
        gt = frame.depth
        ok = valid_ground_truth(gt)
        for n in TOUCHES:
            flat = random_indices(gt, n, np.random.default_rng([seed, n]))
            v, u = np.divmod(flat, w)
            pred = ens.predict(frame.rgb, np.stack([u, v, gt.reshape(-1)[flat]], 1), gradient=False)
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
    print(f"reproduce: python -m bench.uncertainty_parts --seeds {args.seeds}"
          + (f" --weights {args.weights}" if args.weights else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
