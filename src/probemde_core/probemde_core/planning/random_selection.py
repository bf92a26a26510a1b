"""Random Selection (the paper's baseline): n free pixels uniformly at random, without replacement."""
from __future__ import annotations

import numpy as np

from .base import Planner, register_planner
from .pixels import pixels_of


@register_planner
class RandomPlanner(Planner):
    """Random Selection: n free pixels uniformly at random, without replacement."""

    name, label, colour = "random", "Random Selection", "#7f7f7f"
    uncertainty_free = True

    def _select(self, prediction, free, n, generator, measured):
        idx = np.flatnonzero(free)
        return pixels_of(generator.choice(idx, size=n, replace=False), free.shape[1])
