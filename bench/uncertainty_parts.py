"""Which part of U ranks the errors: Spearman(std, |error|) of the total U, the members' spread (epistemic) and
their predicted variance (aleatoric), on validation scenes with 0 and 25 random ground-truth touches.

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100000:100030", help="half-open range of validation scene seeds")
    p.add_argument("--weights", default=None, help="ensemble directory or shipped name (default: the default)")
    args = p.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    ens = Ensemble.load(args.weights)
    w, h = ens.resolution
    rho = {part: {n: [] for n in TOUCHES} for part in ("total", "epistemic", "aleatoric")}
    for seed in range(lo, hi):
        frame = render_frame(AirwayScene.from_seed(seed), w, h)
        gt = frame.depth
        ok = valid_ground_truth(gt)
        for n in TOUCHES:
            flat = random_indices(gt, n, np.random.default_rng([seed, n]))
            v, u = np.divmod(flat, w)
            pred = ens.predict(frame.rgb, np.stack([u, v, gt.reshape(-1)[flat]], 1), gradient=False)
            err = np.abs(pred.depth - gt)[ok]
            for part, var in (("total", pred.variance), ("epistemic", pred.epistemic_variance),
                              ("aleatoric", pred.aleatoric_variance)):
                rho[part][n].append(stats.spearmanr(np.sqrt(var[ok]), err).statistic)
    for part, by_n in rho.items():
        print(f"{part:10s} " + "  ".join(f"{n} touches: {np.mean(v):.3f}" for n, v in by_n.items()))
    print(f"reproduce: python -m bench.uncertainty_parts --seeds {args.seeds}"
          + (f" --weights {args.weights}" if args.weights else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
