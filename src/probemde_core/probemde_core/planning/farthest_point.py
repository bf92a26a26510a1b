"""Farthest point (a coverage baseline beyond the paper, looking at no uncertainty): a maximin design."""
from __future__ import annotations

from .base import Planner, register_planner
from .pixels import farthest_points


@register_planner
class FarthestPointPlanner(Planner):
    """Deterministic maximin design: each pick is the free pixel farthest from every measured pixel and earlier
    pick; with nothing measured the first is the free pixel nearest the centroid of the free pixels. Ties: raster
    order."""

    name, label, colour = "farthest_point", "Farthest Point", "#bcbd22"
    uncertainty_free = True

    def _select(self, prediction, free, n, generator, measured):
        return farthest_points(free, measured, n)
