"""One rendered endoscope frame: the image a scene source renders and the simulation's ground truth beside it."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import PinholeCamera


@dataclass
class Frame:
    """One rendered endoscope frame: what the camera sees and the simulation's ground truth."""

    rgb: np.ndarray        # (H, W, 3) uint8
    depth: np.ndarray      # (H, W) float32, z in camera_optical, metres, NaN where invalid
    camera: PinholeCamera
    tissue: np.ndarray     # (H, W) uint8: 0 none, 1 airway wall, 2 tumour
    scene: Any = None      # the sim.scene.Scene it shows (set by sim.scene.render_frame)
