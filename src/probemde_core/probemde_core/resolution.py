"""The MDE server's ``output_resolution``: the ensemble's grid, the camera's image, or an explicit size."""
from __future__ import annotations

import re

from .errors import ProbeMDEError

#: The output_resolution spellings.
OUTPUT_RESOLUTION_FORMS = "'model', 'camera' or WIDTHxHEIGHT (e.g. 640x480)"

__all__ = ["OUTPUT_RESOLUTION_FORMS", "output_size"]


def output_size(spec: str, model_size: tuple[int, int], camera_size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) that ``spec`` names: 'model', 'camera' or 'WxH'; ProbeMDEError names a bad spec."""
    text = str(spec).strip().lower()
    if text == "model":
        return tuple(model_size)
    if text == "camera":
        return tuple(camera_size)
    m = re.fullmatch(r"(\d+)\s*x\s*(\d+)", text)
    if m is None:
        raise ProbeMDEError(f"output_resolution '{spec}' is not one of {OUTPUT_RESOLUTION_FORMS}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise ProbeMDEError(f"output_resolution {w}x{h} is outside 1x1 .. 8192x8192")
    return w, h
