"""Stein Variance (the paper's baseline): SVGD particles over a density proportional to the ensemble variance U."""
from __future__ import annotations

from .base import register_planner
from .stein import SteinPlanner


@register_planner
class SteinVariancePlanner(SteinPlanner):
    """SVGD over p proportional to U (stein.SteinPlanner)."""

    name, label, colour = "stein_variance", "Stein Variance", "#17becf"
    target = "variance"
