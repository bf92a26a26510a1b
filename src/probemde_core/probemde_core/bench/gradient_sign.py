"""Is the paper's sign convention right here? ProbeMDE's SVGD over max(-dU/dS, 0) vs over max(+dU/dS, 0),
on validation scenes only (never test scenes), with the shipped ensemble and ground-truth touches.

    python -m probemde_core.bench.gradient_sign [--seeds 100000:100024]
"""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from .. import benchmark as bm
from ..ensemble import Ensemble
from ..planners import make_planner


class FlippedGradient:
    """The ProbeMDE planner fed the negated gradient map, i.e. drawn to where +dU/dS is large."""

    name = "probemde_flipped_sign"

    def __init__(self) -> None:
        self.inner = make_planner("probemde")

    def select(self, prediction, measured_mask, n, generator, mask=None):
        return self.inner.select(replace(prediction, gradient=-prediction.gradient), measured_mask, n, generator,
                                 mask=mask)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="100000:100024", help="validation seed range A:B (default 100000:100024)")
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.seeds.split(":"))
    bm.check_seeds(range(lo, hi), "val")
    ens = Ensemble.load()
    planners = {"probemde": make_planner("probemde"), "flipped_sign": FlippedGradient()}
    final = {k: [] for k in planners}
    for seed in range(lo, hi):
        scene = bm.run_scene(ens, seed, planners, 5, 5)
        for k in planners:
            final[k].append(scene.runs[k].metrics[-1])
    print(f"{hi - lo} validation scenes, 25 probes, ground-truth touches")
    for k, rows in final.items():
        print(f"{k}: AbsRel {np.mean([m['abs_rel'] for m in rows]):.4f}  "
              f"RMSE {np.mean([m['rmse'] for m in rows]) * 1e3:.3f} mm")
    print(f"reproduce: python -m probemde_core.bench.gradient_sign --seeds {args.seeds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
