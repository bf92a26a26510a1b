"""Shared shell of the planner studies on validation scenes: the --seeds option and one run per scene."""
from __future__ import annotations

import argparse
import os

from probemde_core.evaluation import benchmark as bm
from probemde_core.model.ensemble import WEIGHTS_ENV, Ensemble
from probemde_core.errors import ProbeMDEError


#: The ensemble these validation studies load: the shipped 64x64 `cpu` one, which their figures in
#: docs/BENCHMARKS.md were measured with (the default until 2026-12-22, when the 128x128 `standard` took over).
STUDY_WEIGHTS = "cpu"
#: The ensemble the arm studies (touch_gap, stop_causes, reach_precision, probe_phases, reach_mask_time) load when
#: neither --weights nor $PROBEMDE_WEIGHTS names one: the shipped 64x64 `noise_aware`, which their figures in
#: docs/BENCHMARKS.md were measured with, whatever ensemble.ARM_TOUCH_WEIGHTS names today.
ARM_STUDY_WEIGHTS = "noise_aware"


def arm_study_weights(given: str | None = None) -> str:
    """``given`` (a --weights), else $PROBEMDE_WEIGHTS, else ARM_STUDY_WEIGHTS."""
    return given or os.environ.get(WEIGHTS_ENV) or ARM_STUDY_WEIGHTS


def validation_seeds(description: str, argv: list[str] | None, default: str = "100000:100024") -> range:
    """Parse ``--seeds A:B`` and check the range lies in the validation split (never tune on test)."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default=default, help=f"validation seed range A:B (default {default})")
    args = ap.parse_args(argv)
    try:
        lo, hi = (int(x) for x in args.seeds.split(":"))
    except ValueError:
        ap.error(f"--seeds expects A:B, got '{args.seeds}'")
    seeds = range(lo, hi)
    try:
        bm.check_seeds(seeds, "val")
    except ProbeMDEError as exc:
        ap.error(str(exc))
    return seeds


def run_validation(planners: dict, seeds: range) -> tuple[Ensemble, dict[str, list[bm.StrategyRun]]]:
    """The studies' ensemble (STUDY_WEIGHTS), and every planner's run (5 x 5 ground-truth touches) on every scene."""
    ens = Ensemble.load(STUDY_WEIGHTS)
    runs = {k: [] for k in planners}
    for seed in seeds:
        scene = bm.run_scene(ens, seed, planners, 5, 5)
        for k in planners:
            runs[k].append(scene.runs[k])
    return ens, runs
