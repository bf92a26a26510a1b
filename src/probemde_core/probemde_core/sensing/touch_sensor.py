"""The simulated world a benchmark probes: render a scene, say which pixels may be probed, touch them.

One interface for every touch sensor (docs/ARCHITECTURE.md, "Adding a touch sensor"): ``render`` a
scene seed at the ensemble's resolution, ``allowed`` pixels of that frame (valid depth, and whatever the
sensor can reach), and ``toucher`` -- a fresh sensor per (frame, strategy), so no strategy inherits
another's state -- that maps pixels (n, 2) to (n, 3) rows (u, v, depth_m), NaN where a touch failed.
"""
from __future__ import annotations

from typing import Any, Callable, Protocol

import numpy as np

from ..sim.scene import render_frame
from ..sim.scene import DEFAULT_SCENE_KIND, make_scene

#: toucher(pixels (n, 2) int (u, v)) -> (n, 3) float (u, v, depth_m) on the frame's grid; NaN row = failed
Toucher = Callable[[np.ndarray], np.ndarray]

__all__ = ["World", "Toucher", "GroundTruthWorld", "valid_depth", "ground_truth_touch"]


class World(Protocol):
    name: str

    def render(self, seed: int, width: int, height: int) -> Any: ...

    def allowed(self, frame: Any) -> np.ndarray | Callable[[Any], np.ndarray]: ...

    def toucher(self, frame: Any, strategy: str) -> Toucher: ...


def valid_depth(frame: Any) -> np.ndarray:
    """(H, W) pixels with finite positive ground-truth depth."""
    gt = np.asarray(frame.depth, dtype=np.float64)
    return np.isfinite(gt) & (gt > 0)


def ground_truth_touch(frame: Any, pixels: np.ndarray) -> np.ndarray:
    """The paper's simulated touch: the ground-truth depth at each chosen pixel."""
    px = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    depth = np.asarray(frame.depth, dtype=np.float64)[px[:, 1], px[:, 0]]
    return np.column_stack([px.astype(np.float64), depth])


class GroundTruthWorld:
    """The paper's simulation: procedural airway scenes, touched depth = ground truth at the pixel."""

    name = "ground_truth_touch"

    def __init__(self, scene_kind: str = DEFAULT_SCENE_KIND):
        self.scene_kind = scene_kind

    def render(self, seed: int, width: int, height: int) -> Any:
        return render_frame(make_scene(int(seed), kind=self.scene_kind), int(width), int(height))

    def allowed(self, frame: Any) -> np.ndarray:
        return valid_depth(frame)

    def toucher(self, frame: Any, strategy: str) -> Toucher:
        return lambda pixels: ground_truth_touch(frame, pixels)
