"""Spaced random (a coverage baseline beyond the paper, looking at no uncertainty): random pixels kept apart."""
from __future__ import annotations

import numpy as np

from ..errors import ProbeMDEError
from .base import Planner, register_planner
from .pixels import spaced_points


@register_planner
class SpacedRandomPlanner(Planner):
    """Uniform among free pixels farther than ``exclusion_radius`` (image units, as the SVGD planners' default)
    from every measured pixel and every earlier pick of the batch; the radius halves whenever no such pixel is
    left."""

    name, label, colour = "spaced_random", "Spaced Random", "#8c564b"
    uncertainty_free = True

    def __init__(self, mask: np.ndarray | None = None, *, exclusion_radius: float = 0.15):
        super().__init__(mask)
        if not exclusion_radius >= 0:
            raise ProbeMDEError(f"exclusion_radius must be >= 0, got {exclusion_radius}")
        self.exclusion_radius = float(exclusion_radius)

    def _select(self, prediction, free, n, generator, measured):
        return spaced_points(free, measured, n, self.exclusion_radius * (max(free.shape) - 1), generator)
