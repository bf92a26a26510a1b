"""The paper's simulated touch sensor: the touched depth is the ground truth at the chosen pixel."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..sim.scene import Frame
from .touch_sensor import Toucher, TouchSensor, register_touch_sensor

__all__ = ["GroundTruthSensor", "ground_truth_touch"]


def ground_truth_touch(frame: Any, pixels: np.ndarray) -> np.ndarray:
    """The paper's simulated touch: the ground-truth depth at each chosen pixel."""
    px = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    depth = np.asarray(frame.depth, dtype=np.float64)[px[:, 1], px[:, 0]]
    return np.column_stack([px.astype(np.float64), depth])


@register_touch_sensor
class GroundTruthSensor(TouchSensor):
    """The paper's simulation: touched depth = ground truth at the pixel."""

    probe, name = "gt", "ground_truth_touch"

    def toucher(self, frame: Frame, strategy: str) -> Toucher:
        return lambda pixels: ground_truth_touch(frame, pixels)
