"""`probemde benchmark --probe arm`: the simulated arm as the benchmark's touch sensor.

Planners choose among pixels the arm can reach; every strategy gets a fresh simulated arm (its own
model errors and tube state), seeded by (generator seed, scene seed, strategy). Failed probes
(unreachable, no contact, safety stop) give NaN rows and count against the strategy's budget.
"""
from __future__ import annotations

import zlib
from typing import Any

import numpy as np

from ..render import render_frame
from ..scene import AirwayScene
from ..world import Toucher, valid_depth
from .config import ArmConfig, load_arm_config
from .probe import ArmTouch
from .workspace import reachability_mask


class ArmWorld:
    """World (see probemde_core.world) whose touches are probes of the simulated concentric-tube arm."""

    name = "arm_touch"

    def __init__(self, cfg: ArmConfig | None = None, seed: int = 0):
        self.cfg = cfg if cfg is not None else load_arm_config()
        self.seed = int(seed)
        self._scenes: dict[int, tuple[Any, AirwayScene]] = {}     # id(frame) -> (frame, scene), one at a time

    def render(self, seed: int, width: int, height: int) -> Any:
        scene = AirwayScene.from_seed(int(seed))
        frame = render_frame(scene, int(width), int(height))
        self._scenes = {id(frame): (frame, scene)}
        return frame

    def allowed(self, frame: Any) -> np.ndarray:
        """Valid pixels whose ray the arm can trace to the surface (from the scene's true depth)."""
        return valid_depth(frame) & reachability_mask(frame.camera, np.asarray(frame.depth, dtype=np.float64),
                                                      self.cfg)

    def toucher(self, frame: Any, strategy: str) -> Toucher:
        scene = self._scenes[id(frame)][1]
        rng = np.random.default_rng([self.seed, int(scene.params["seed"]), zlib.crc32(strategy.encode())])
        return ArmTouch(scene, frame.camera, self.cfg, rng)
