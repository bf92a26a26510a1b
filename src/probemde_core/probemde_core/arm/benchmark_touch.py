"""`probemde benchmark --probe arm`: touched depths from the simulated arm instead of ground truth.

One simulated arm per scene probes every pixel a strategy asks for; failures (unreachable, no
contact, safety stop) give no depth but still count against the strategy's probe budget.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..scene import AirwayScene
from .config import ArmConfig, load_arm_config
from .probe import ArmTouch
from .workspace import reachability_mask


class ArmProbing:
    """render / touch / allowed callables for benchmark.run_benchmark, backed by the simulated arm."""

    __name__ = "arm_touch"

    def __init__(self, cfg: ArmConfig | None = None, seed: int = 0):
        self.cfg = cfg if cfg is not None else load_arm_config()
        self.seed = int(seed)
        self._touch: dict[int, tuple[Any, ArmTouch]] = {}    # frame id -> (frame, its arm)

    def render(self, seed: int, width: int, height: int):
        """The benchmark frame of ``seed``, remembering its scene for the arm."""
        scene = AirwayScene.from_seed(int(seed))
        frame = scene.render(int(width), int(height))
        rng = np.random.default_rng([self.seed, int(seed)])
        self._touch = {id(frame): (frame, ArmTouch(scene, frame.camera, self.cfg, rng))}   # one scene at a time
        return frame

    def allowed(self, frame) -> np.ndarray:
        """Pixels whose ray the arm can trace to the surface (from the scene's true depth)."""
        return reachability_mask(frame.camera, np.asarray(frame.depth, dtype=np.float64), self.cfg)

    def __call__(self, frame, pixels: np.ndarray) -> np.ndarray:
        """(n, 3) measured (u, v, depth_m) per pixel; NaN rows where the probe failed."""
        return self._touch[id(frame)][1].many(frame, pixels)
