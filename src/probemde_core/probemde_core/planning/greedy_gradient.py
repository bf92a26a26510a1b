"""Greedy Gradient (the paper's baseline): the free pixels of largest |dU_total/dS|."""
from __future__ import annotations

import numpy as np

from ..model.prediction import Prediction
from .base import register_planner
from .greedy import GreedyPlanner
from .pixels import finite_or


@register_planner
class GreedyGradientPlanner(GreedyPlanner):
    """Greedy Gradient: the pixels of largest |dU_total/dS|."""

    name, label, colour = "greedy_gradient", "Greedy Gradient", "#ff7f0e"
    score = "gradient_magnitude"

    def score_map(self, prediction: Prediction) -> np.ndarray:
        return finite_or(np.abs(np.asarray(prediction.gradient, dtype=np.float64)), -np.inf)
