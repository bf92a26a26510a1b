"""Checks of single values where they enter the system (messages, files, configs, the command line).

Each check returns the value as its Python type, or raises ``error`` (ValueError unless the caller names its own
error type, e.g. StatusError or SceneError) with one line naming the field, the value and what was expected.
"""
from __future__ import annotations

import math
import numbers
from typing import Any

#: the largest integer a ROS int64 field, numpy's int64 and torch's seeds hold
INT64_MAX = 2**63 - 1
#: the largest seed or view index (the nodes' seed parameters are 32-bit: 0 .. 2^31 - 1)
MAX_SEED = 2**31 - 1
#: the largest image side in pixels a camera, a message or a config may name (an 8K sensor is 7680 wide)
MAX_IMAGE_SIDE = 16384
#: Farthest a measured contact may lie in front of the camera [m]: no endoscopic touch is a metre away, so a point
#: beyond this is a broken driver's, and subscribers drop it with a warning.
MAX_MEASUREMENT_DEPTH_M = 1.0


def shown(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters, for an error line (a hostile value may be megabytes long)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _fmt(bound: float) -> str:
    return f"{bound:g}" if isinstance(bound, float) else str(bound)


def is_int(value: Any) -> bool:
    """An integer (numpy's too), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A finite real number (numpy scalars too); a bool is not a number."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:                      # an int beyond float's range: finite, but absurd anywhere here
        return False


def check_int(value: Any, name: str, lo: int = 0, hi: int = INT64_MAX,
              error: type[Exception] = ValueError) -> int:
    """``value`` as an int in [lo, hi] (default: a non-negative int64)."""
    if not is_int(value) or not lo <= int(value) <= hi:
        raise error(f"{name} = {shown(value)} is not an integer from {_fmt(lo)} to {_fmt(hi)}")
    return int(value)


def check_number_fields(d: dict, scalars: dict, vectors: dict, error: type[Exception] = ValueError) -> None:
    """Fields of a description that are one finite number in its [lo, hi] (``scalars``: name -> (lo, hi)) or a list
    with one such number per span (``vectors``: name -> ((lo, hi), ...)); ``error`` names the first that is not."""
    for key, (lo, hi) in scalars.items():
        if not is_number(d[key]) or not lo <= d[key] <= hi:
            raise error(f"scene field '{key}'={shown(d[key])} must be a finite number in [{lo:g}, {hi:g}]")
    for key, spans in vectors.items():
        v = d[key]
        if not isinstance(v, list) or len(v) != len(spans) or not all(
                is_number(x) and lo <= x <= hi for x, (lo, hi) in zip(v, spans)):
            raise error(f"scene field '{key}'={shown(v, 80)} must be a list of {len(spans)} finite numbers in "
                        + ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in spans))


def check_float(value: Any, name: str, lo: float = 0.0, hi: float = math.inf, *, lo_open: bool = False,
                unit: str = "", error: type[Exception] = ValueError) -> float:
    """``value`` as a finite float in [lo, hi] ((lo, hi] with ``lo_open``); ``unit`` names its unit in the error."""
    ok = is_number(value) and (lo < float(value) if lo_open else lo <= float(value)) and float(value) <= hi
    if not ok:
        left = "(" if lo_open else "["
        span = (f"in {left}{_fmt(lo)}, {_fmt(hi)}]" if hi < math.inf
                else f"{'>' if lo_open else '>='} {_fmt(lo)}")
        raise error(f"{name} = {shown(value)} is not a finite number {span}{' ' + unit if unit else ''}")
    return float(value)
