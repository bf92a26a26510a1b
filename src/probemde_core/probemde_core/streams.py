"""The random streams of one run on one scene: the benchmark's planners and simulated arms draw from a generator
keyed by (generator seed, scene seed, strategy), so a live session on a simulated scene, whose planner and arm
driver take the same keys, draws what the benchmark's row for that scene drew."""
from __future__ import annotations

import zlib

import numpy as np

__all__ = ["run_generator"]


def run_generator(generator_seed: int, scene_seed: int, strategy: str) -> np.random.Generator:
    """An independent, order-free generator per (run, scene, strategy); each consumer (planner, arms) takes its own."""
    return np.random.default_rng([int(generator_seed), int(scene_seed), zlib.crc32(str(strategy).encode())])
