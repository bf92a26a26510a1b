"""ProbeMDE (the paper's method): SVGD particles over the negated, normalised gradient of U_total with respect
to the sparse-depth map, where a touch would reduce the uncertainty most."""
from __future__ import annotations

from .base import register_planner
from .stein import SteinPlanner


@register_planner
class ProbeMDEPlanner(SteinPlanner):
    """SVGD over p proportional to max(-dU_total/dS, 0) (stein.SteinPlanner)."""

    name, label, colour = "probemde", "ProbeMDE (Ours)", "#d62728"
    target = "negative_gradient"
