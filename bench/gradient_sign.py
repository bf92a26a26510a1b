"""Is the paper's sign convention right here? ProbeMDE's SVGD over max(-dU/dS, 0) against SVGD over
max(+dU/dS, 0) and over |dU/dS|, on validation scenes only (never test scenes), with the shipped ensemble
and ground-truth touches; paired differences against the paper's sign with 95 % CIs.

    python -m bench.gradient_sign [--seeds 100000:100024]
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from probemde_core.planning.planners import make_planner
from probemde_core.evaluation.stats import paired_comparison
from bench.validation import run_validation, validation_seeds


class TransformedGradient:
    """The ProbeMDE planner fed a transformed gradient map: 'flipped' (drawn to +dU/dS) or 'magnitude' (|dU/dS|)."""

    def __init__(self, transform: str) -> None:
        self.name = f"probemde_{transform}"
        self.transform = {"flipped": lambda g: -g, "magnitude": lambda g: -np.abs(g)}[transform]
        self.inner = make_planner("probemde")

    def select(self, prediction, measured_mask, n, generator, mask=None):
        return self.inner.select(replace(prediction, gradient=self.transform(prediction.gradient)), measured_mask,
                                 n, generator, mask=mask)


def main(argv: list[str] | None = None) -> int:
    seeds = validation_seeds(__doc__, argv)
    planners = {"probemde": make_planner("probemde"), "flipped_sign": TransformedGradient("flipped"),
                "magnitude": TransformedGradient("magnitude")}
    _, runs = run_validation(planners, seeds)
    final = {k: [r.metrics[-1] for r in rs] for k, rs in runs.items()}
    print(f"{len(seeds)} validation scenes, 25 probes, ground-truth touches")
    for k, rows in final.items():
        line = (f"{k:14s} AbsRel {np.mean([m['abs_rel'] for m in rows]):.4f}  "
                f"RMSE {np.mean([m['rmse'] for m in rows]) * 1e3:.3f} mm")
        if k != "probemde":
            d = paired_comparison(rows, final["probemde"])
            line += "   minus paper's sign: " + ", ".join(
                f"{name} {d[key]['mean_difference'] * f:+.4f} ± {d[key]['ci95'] * f:.4f} (p {d[key]['p_ttest']:.3f})"
                for key, name, f in (("abs_rel", "AbsRel", 1.0), ("rmse", "RMSE [mm]", 1e3)))
        print(line)
    print(f"reproduce: python -m bench.gradient_sign --seeds {seeds.start}:{seeds.stop}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
