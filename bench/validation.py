"""Shared shell of the timing tools on validation scenes: the --seeds option and the ensembles they load."""
from __future__ import annotations

import argparse
import os

from probemde_core.evaluation import benchmark as bm
from probemde_core.model.ensemble import WEIGHTS_ENV
from probemde_core.errors import ProbeMDEError


#: The ensemble the exact-touch timings (planning_time) load: the shipped 64x64 `cpu` one, which their figures in
#: docs/BENCHMARKS.md were measured with, whatever the default ensemble is.
STUDY_WEIGHTS = "cpu"
#: The ensemble the arm timings (reach_mask_time) load when neither --weights nor $PROBEMDE_WEIGHTS names one: the
#: shipped 64x64 `noise_aware`, which their figures in docs/BENCHMARKS.md were measured with, whatever
#: ensemble.ARM_TOUCH_WEIGHTS names.
ARM_STUDY_WEIGHTS = "noise_aware"


def arm_study_weights(given: str | None = None) -> str:
    """``given`` (a --weights), else $PROBEMDE_WEIGHTS, else ARM_STUDY_WEIGHTS."""
    return given or os.environ.get(WEIGHTS_ENV) or ARM_STUDY_WEIGHTS


def validation_parser(description: str, default: str = "100000:100024") -> argparse.ArgumentParser:
    """A tool's parser with ``--seeds A:B`` (validation scenes); read it back with ``validation_seeds``."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default=default, help=f"validation seed range A:B (default {default})")
    return ap


def validation_seeds(ap: argparse.ArgumentParser, args: argparse.Namespace) -> range:
    """``args.seeds`` as a range, checked to lie in the validation split (never tune on test); else ap.error."""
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
