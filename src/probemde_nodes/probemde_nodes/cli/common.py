"""Argument types and options shared by the subcommands."""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from tqdm import tqdm


def _number(text: str, cast, valid, what: str):
    """Parse ``text`` with ``cast`` and check ``valid``; an argparse error that names ``what`` otherwise."""
    try:
        value = cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'") from None
    if not valid(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
    return value


def positive_int(text: str) -> int:
    return _number(text, int, lambda v: v > 0, "a positive integer")


def non_negative_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 0, "a non-negative integer")


def positive_float(text: str) -> float:
    return _number(text, float, lambda v: math.isfinite(v) and v > 0, "a positive number")


def non_negative_float(text: str) -> float:
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a non-negative number")


def probability(text: str) -> float:
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a number from 0 to 1")


#: Largest scene seed (the nodes' seed parameters are 32-bit: 0 .. 2^31 - 1).
MAX_SEED = 2**31 - 1
#: Largest image side the renderer is asked for (sphere tracing cost grows with the pixel count).
MAX_RESOLUTION = 4096


def seed(text: str) -> int:
    return _number(text, int, lambda v: 0 <= v <= MAX_SEED, f"a seed from 0 to {MAX_SEED}")


def field_of_view(text: str) -> float:
    """A horizontal field of view in degrees, strictly between 1 and 179 (what a pinhole camera can have)."""
    return _number(text, float, lambda v: math.isfinite(v) and 1.0 < v < 179.0,
                   "a field of view between 1 and 179 degrees")


def resolution(text: str) -> tuple[int, int]:
    """'128' or '160x128' (width x height) -> (width, height)."""
    parts = text.lower().split("x")
    try:
        w, h = (int(parts[0]), int(parts[0])) if len(parts) == 1 else (int(parts[0]), int(parts[1]))
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(f"expected a resolution like 128 or 160x128, got '{text}'") from None
    if len(parts) > 2 or w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive resolution like 128 or 160x128, got '{text}'")
    if max(w, h) > MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(f"resolution {w}x{h} is larger than {MAX_RESOLUTION} pixels a side")
    return w, h


def seed_range(text: str) -> tuple[int, int]:
    """'A:B' -> half-open range (A, B) with A < B."""
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a seed range A:B, got '{text}'") from None
    if a < 0 or b <= a:
        raise argparse.ArgumentTypeError(f"seed range A:B needs 0 <= A < B, got '{text}'")
    return a, b


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="PATH", type=Path, default=None,
                        help="also write the results as JSON to PATH")


def progress(iterable=None, *, total: int | None = None, desc: str = "", unit: str = "it", disable=None):
    """A tqdm bar on stderr; hidden when PROBEMDE_NO_PROGRESS is set (logs, CI)."""
    if disable is None:
        disable = bool(os.environ.get("PROBEMDE_NO_PROGRESS"))
    return tqdm(iterable, total=total, desc=desc, unit=unit, dynamic_ncols=True, leave=False, disable=disable)
