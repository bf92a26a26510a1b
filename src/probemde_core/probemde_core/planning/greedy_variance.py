"""Greedy Variance (the paper's baseline): the free pixels of highest ensemble variance U."""
from __future__ import annotations

import numpy as np

from ..model.prediction import Prediction
from .base import register_planner
from .greedy import GreedyPlanner
from .pixels import finite_or


@register_planner
class GreedyVariancePlanner(GreedyPlanner):
    """Greedy Variance: the pixels of highest ensemble variance U."""

    name, label, colour = "greedy_variance", "Greedy Variance", "#1f77b4"
    score = "variance"

    def score_map(self, prediction: Prediction) -> np.ndarray:
        return finite_or(prediction.variance, -np.inf)
