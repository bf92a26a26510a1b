"""What the paper's greedy baselines share: the n free pixels with the highest score."""
from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..errors import ProbeMDEError
from ..model.prediction import Prediction
from .base import Planner
from .pixels import pixels_of


class GreedyPlanner(Planner):
    """The n free pixels with the highest ``score_map`` (ties: raster order)."""

    score: ClassVar[str] = ""

    def score_map(self, prediction: Prediction) -> np.ndarray:
        raise NotImplementedError

    def _select(self, prediction, free, n, generator, measured):
        score = self.score_map(prediction)
        if score.shape != free.shape:
            raise ProbeMDEError(f"{self.score} map has shape {score.shape}, depth is {free.shape}")
        idx = np.flatnonzero(free)
        order = np.argsort(-score.reshape(-1)[idx], kind="stable")[:n]
        return pixels_of(idx[order], free.shape[1])
