"""Look-ahead planner (beyond the paper): touch where the ensemble predicts its uncertainty would drop most.

ProbeMDE follows dU_total/dS, a first-order signal; this planner asks the ensemble directly. It draws a
pool of ``candidates`` free pixels spaced like ``spaced_random`` (uniform among free pixels farther than
``exclusion_radius`` from every measured pixel and earlier candidate; the radius halves when none is left;
``pool='farthest'``: the first ``candidates`` of a farthest-point design, as ``farthest_point`` picks them),
hallucinates a touch at each -- at the ensemble mean depth there ('mean') or once per member at that member's
own depth, averaged ('members', the expectation under the ensemble's spread) -- and scores it by the U_total
the ensemble predicts with that touch added to the sparse set (``objective='u_total'``; 'u_free': mean U over
the free pixels only). All candidates run as one batched ``Ensemble.predict_batch(..., gradient=False)``.
Picks are the lowest scores, each kept ``exclusion_radius`` from the earlier picks (halving as above); with
``rescore`` > 0 the best ``rescore`` remaining candidates are re-scored after every pick with the picks so far
touched too (lazy greedy on the reduction of U_total), which costs ``rescore`` more forwards per pick.
With ``relative`` the objective is taken over the relative variance, variance / depth² (to first order the
variance of ln depth; what an ensemble with ``uncertainty='log_depth'`` already gives): the paper's U in m² is
dominated by the far lumen, and chasing it made the arm's touches worsen RMSE (docs/BENCHMARKS.md).
``depth_power`` p sets the weight between them: variance / depth^p (2: relative, 0: the paper's U; 1 between,
a touch's worth in metres of error rather than in m² or in fractions of the depth).

``scorer='surrogate'`` reads the gains off a learned surrogate fitted to this ensemble's hallucinated gains
(planning.touch_gain, stored beside the ensemble) instead of asking the ensemble: no forward pass, milliseconds
an iteration. It knows the default objective only (the relative U_total of one touch at the mean; rescore is
refused). ``scorer='auto'`` (the default) uses it where the ensemble has one and the objective options are the
defaults, else asks the ensemble.

Cost per iteration: (candidates + rescore * (n - 1)) forward passes, times K members with 'members'.
The ensemble comes from the constructor or ``bind``; the benchmark, the exhaustive protocol and the planner
node bind theirs. It needs ``Prediction.rgb`` and ``Prediction.sparse_points`` (what the ensemble was given).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from ..model.ensemble import scale_points
from ..errors import ProbeMDEError
from .base import Planner, register_planner
from .pixels import farthest_points, spaced_indices, spaced_points
from ..model.prediction import Prediction
from .touch_gain import GAIN_FILE, TouchGainModel, load_touch_gain, relative_variance

__all__ = ["LookaheadPlanner", "HALLUCINATIONS", "OBJECTIVES", "POOLS", "SCORERS"]

#: how a hallucinated touch gets its depth: the ensemble mean, or each member's own depth (one touch per member)
HALLUCINATIONS = ("mean", "members")
#: what a candidate is scored by after its hallucinated touch: U_total, or the mean U over the free pixels
OBJECTIVES = ("u_total", "u_free")
#: how the candidates are drawn: spaced random (spaced_random's rule) or a farthest-point design (farthest_point's)
POOLS = ("spaced", "farthest")
#: who scores a candidate: the ensemble, predicting with the touch hallucinated, or the surrogate fitted to it
SCORERS = ("auto", "ensemble", "surrogate")


@register_planner
class LookaheadPlanner(Planner):
    """Pick the pixels whose hallucinated touch leaves the lowest predicted uncertainty (module docstring).

    Defaults: candidates=16, hallucination='mean', objective='u_total', rescore=0, exclusion_radius=0.15 (image
    units, as the SVGD planners), relative=True, depth_power=2, scorer='auto', chosen on validation scenes
    (docs/BENCHMARKS.md; 'members' costs K times more forwards); the arms' touches pin ``relative``
    (``arm_touch_options``).
    ``last_candidates`` (C, 2) and ``last_scores`` (C,) keep the pool and its first scores of the last select.
    """

    name, label, colour = "lookahead", "Look-ahead (beyond the paper)", "#9467bd"
    predicts_itself = True
    #: chosen on validation scenes with the arms, kept whatever the default for ideal touches is
    arm_touch_options = {"relative": True}

    def __init__(self, mask: np.ndarray | None = None, *, ensemble: Any = None, candidates: int = 16,
                 exclusion_radius: float = 0.15, hallucination: str = "mean", objective: str = "u_total",
                 rescore: int = 0, relative: bool = True, pool: str = "spaced", depth_power: float = 2.0,
                 scorer: str = "auto"):
        super().__init__(mask)
        if int(candidates) < 1:
            raise ProbeMDEError(f"candidates must be >= 1, got {candidates}")
        if not exclusion_radius >= 0:
            raise ProbeMDEError(f"exclusion_radius must be >= 0, got {exclusion_radius}")
        if hallucination not in HALLUCINATIONS:
            raise ProbeMDEError(f"hallucination must be one of {', '.join(HALLUCINATIONS)}, got '{hallucination}'")
        if objective not in OBJECTIVES:
            raise ProbeMDEError(f"objective must be one of {', '.join(OBJECTIVES)}, got '{objective}'")
        if int(rescore) < 0:
            raise ProbeMDEError(f"rescore must be >= 0, got {rescore}")
        if not 0.0 <= float(depth_power) <= 4.0:
            raise ProbeMDEError(f"depth_power must be within [0, 4], got {depth_power}")
        if pool not in POOLS:
            raise ProbeMDEError(f"pool must be one of {', '.join(POOLS)}, got '{pool}'")
        if scorer not in SCORERS:
            raise ProbeMDEError(f"scorer must be one of {', '.join(SCORERS)}, got '{scorer}'")
        if scorer == "surrogate" and int(rescore):
            raise ProbeMDEError("rescore asks the ensemble again after every pick: use it with scorer 'ensemble'")
        self.candidates, self.exclusion_radius = int(candidates), float(exclusion_radius)
        self.hallucination, self.objective, self.rescore = hallucination, objective, int(rescore)
        self.relative, self.pool, self.depth_power = bool(relative), pool, float(depth_power)
        self.scorer = scorer
        self.ensemble = None
        self.gain_model: TouchGainModel | None = None
        if ensemble is not None:
            self.bind(ensemble)
        self.last_candidates = np.zeros((0, 2), dtype=np.int64)
        self.last_scores = np.zeros(0)

    def bind(self, ensemble: Any) -> "LookaheadPlanner":
        """Plan with ``ensemble`` (an ``Ensemble``: anything with ``predict`` and ``predict_batch``)."""
        if not (hasattr(ensemble, "predict_batch") and hasattr(ensemble, "predict")):
            raise ProbeMDEError(f"lookahead needs an Ensemble to predict with, got {type(ensemble).__name__}")
        directory = getattr(ensemble, "config", {}).get("directory")
        self.gain_model = None
        if self.scorer == "surrogate":
            if directory is None:
                raise ProbeMDEError("lookahead.scorer=surrogate needs an ensemble loaded from a directory (its "
                                    f"surrogate is {GAIN_FILE} there)")
            self.gain_model = load_touch_gain(directory)
        elif self.scorer == "auto" and self._default_objective() and directory is not None \
                and (Path(directory) / GAIN_FILE).is_file():
            self.gain_model = load_touch_gain(directory)
        self.ensemble = ensemble
        return self

    def _default_objective(self) -> bool:
        """Whether the scoring options are the ones the surrogate was fitted to."""
        return (self.hallucination, self.objective, self.rescore, self.relative, self.depth_power) == \
            ("mean", "u_total", 0, True, 2.0)

    @property
    def scores_with(self) -> str:
        """'surrogate' or 'ensemble': who scores the candidates, as bound."""
        return "surrogate" if self.gain_model is not None else "ensemble"

    # ------------------------------------------------------------------ scoring

    def _check(self, prediction: Prediction) -> None:
        if self.ensemble is None:
            raise ProbeMDEError("lookahead has no ensemble to predict with: make_planner('lookahead', ensemble=E) "
                                "or planner.bind(E) (the benchmark, exhaustive protocol and planner node bind theirs)")
        if prediction.rgb is None or prediction.sparse_points is None:
            missing = "rgb" if prediction.rgb is None else "sparse_points"
            raise ProbeMDEError(f"lookahead needs Prediction.{missing}, what the ensemble was given "
                                "(Ensemble.predict fills it; the planner node fills it from the camera and the loop)")

    def touch_depths(self, prediction: Prediction) -> np.ndarray:
        """(M, H, W) depths a hallucinated touch takes on the prediction's grid: the mean (M = 1) or each member's."""
        if self.hallucination == "mean":
            return np.asarray(prediction.depth, dtype=np.float64)[None]
        members = prediction.members
        if members is None:                      # e.g. from the MDE server's topics: predict them here
            self._check(prediction)
            members = self.ensemble.predict(prediction.rgb, prediction.sparse_points, gradient=False).members
        members = np.asarray(members, dtype=np.float32)
        h, w = np.shape(prediction.depth)
        if members.shape[1:] != (h, w):
            members = np.stack([cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR) for m in members])
        return members.astype(np.float64)

    def score(self, prediction: Prediction, pixels: np.ndarray, given: np.ndarray | None = None,
              depths: np.ndarray | None = None, free: np.ndarray | None = None) -> np.ndarray:
        """(C,) the objective after a hallucinated touch at each pixel (u, v) of the prediction's grid, with the
        pixels ``given`` (P, 2) touched too, averaged over the M hallucinated depths; one batched prediction."""
        self._check(prediction)
        pixels = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
        given = np.zeros((0, 2), dtype=np.int64) if given is None else np.asarray(given, dtype=np.int64).reshape(-1, 2)
        depths = self.touch_depths(prediction) if depths is None else depths
        if not len(pixels):
            return np.zeros(0)
        rgb = np.asarray(prediction.rgb)
        grid = tuple(np.shape(prediction.depth))[::-1]            # (W, H)
        image = (rgb.shape[1], rgb.shape[0])
        base = np.asarray(prediction.sparse_points, dtype=np.float64).reshape(-1, 3)
        m, c = len(depths), len(pixels)

        def touches(px: np.ndarray) -> np.ndarray:             # (M, n, 3) (u, v, depth_m) on the image's grid
            d = depths[:, px[:, 1], px[:, 0]]
            uvd = np.concatenate([np.broadcast_to(px, (m,) + px.shape).astype(np.float64), d[..., None]], axis=2)
            return scale_points(uvd.reshape(-1, 3), grid, image).reshape(m, len(px), 3)

        cand, fixed = touches(pixels), touches(given)
        sets = [np.concatenate([base, fixed[k], cand[k, i:i + 1]]) for k in range(m) for i in range(c)]
        preds = self.ensemble.predict_batch([rgb] * len(sets), sets, gradient=False)
        region = None
        if self.objective == "u_free":
            region = np.ones(np.shape(prediction.depth), dtype=bool) if free is None else np.asarray(free, dtype=bool)
            if preds[0].variance.shape != region.shape:
                raise ProbeMDEError(f"objective u_free needs the ensemble's grid {preds[0].variance.shape} to be "
                                    f"the prediction's {region.shape}")
        u = np.array([self._objective_of(p, region) for p in preds])
        return u.reshape(m, c).mean(axis=0)

    def _objective_of(self, prediction: Prediction, region: np.ndarray | None) -> float:
        """The objective of one prediction: the mean of its (relative) variance over ``region`` (None: all)."""
        relative = self.relative and self.depth_power > 0 and getattr(self.ensemble, "uncertainty", "depth") == "depth"
        if not relative and region is None:
            return float(prediction.u_total)
        variance = np.asarray(prediction.variance, dtype=np.float64)
        if relative:
            depth = np.asarray(prediction.depth, dtype=np.float64)
            variance = variance / np.maximum(depth ** self.depth_power, 1e-6 ** self.depth_power)
        return float(np.mean(variance if region is None or not region.any() else variance[region]))

    def _objective_now(self, prediction: Prediction, free: np.ndarray) -> float:
        """The objective of ``prediction`` itself (no hallucinated touch), so scores become reductions."""
        return self._objective_of(prediction, free if self.objective == "u_free" else None)

    # ------------------------------------------------------------------ selection

    def _pool(self, free: np.ndarray, measured: np.ndarray, size: int, radius_px: float,
              generator: np.random.Generator) -> np.ndarray:
        """(size, 2) candidates: spaced random among the free pixels (SpacedRandomPlanner's rule), or with
        pool='farthest' a farthest-point design (FarthestPointPlanner's)."""
        if self.pool == "farthest":
            return farthest_points(free, measured, size)
        return spaced_points(free, measured, size, radius_px, generator)

    def _select(self, prediction, free, n, generator, measured):
        radius_px = self.exclusion_radius * (max(free.shape) - 1)
        if self.scorer == "surrogate" and self.gain_model is None:
            raise ProbeMDEError("lookahead.scorer=surrogate has no surrogate: bind the ensemble it was fitted to")
        if self.gain_model is not None:
            pool = self._pool(free, measured, min(max(self.candidates, n), int(free.sum())), radius_px, generator)
            vrel = relative_variance(prediction.variance, prediction.depth)
            gain = self.gain_model.gains(vrel, prediction.depth, measured, pool)
            self.last_candidates, self.last_scores = pool, -gain   # lower is better, as the ensemble's scores
            return pool[self._pick(pool, gain, n, radius_px)]
        self._check(prediction)
        pool = self._pool(free, measured, min(max(self.candidates, n), int(free.sum())), radius_px, generator)
        depths = self.touch_depths(prediction)
        scores = self.score(prediction, pool, depths=depths, free=free)
        self.last_candidates, self.last_scores = pool, scores.copy()
        u_now = [self._objective_now(prediction, free)]
        gain = u_now[0] - scores                                   # predicted reduction of U, all fresh

        def rescore(picks: list[int], remaining: np.ndarray) -> None:   # lazy greedy: the best left, asked again
            u_now[0] -= gain[picks[-1]]
            if self.rescore and len(picks) < n and remaining.any():
                left = np.flatnonzero(remaining)
                top = left[np.argsort(-gain[left], kind="stable")[:self.rescore]]
                gain[top] = u_now[0] - self.score(prediction, pool[top], given=pool[picks], depths=depths, free=free)

        return pool[self._pick(pool, gain, n, radius_px, rescore)]

    @staticmethod
    def _pick(pool: np.ndarray, gain: np.ndarray, n: int, radius_px: float,
              after_pick: Callable[[list[int], np.ndarray], None] | None = None) -> list[int]:
        """The indices of n picks by gain, each ``radius_px`` from the earlier picks (halving when none is left);
        ``after_pick(picks, remaining)`` may update ``gain`` in place after each."""
        to_picks = np.full(len(pool), np.inf)
        remaining = np.ones(len(pool), dtype=bool)
        picks: list[int] = []
        for _ in range(n):
            idx = spaced_indices(remaining, to_picks, radius_px)
            j = int(idx[np.argmax(gain[idx])])                    # first best: pool order (the generator's)
            picks.append(j)
            remaining[j] = False
            to_picks = np.minimum(to_picks, np.hypot(*(pool - pool[j]).T))
            if after_pick is not None:
                after_pick(picks, remaining)
        return picks
