"""The live session's ProbingLoop, as the planner node builds it: planners restricted to what the arm can
reach in the *predicted* depth, exhaustive grids, arm contacts mapped onto the prediction's grid, and for
planners that predict themselves (lookahead) the image and touches the MDE server gave its ensemble."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..arm import reachability_mask
from ..arm.arm_config import ArmConfig
from ..camera import PinholeCamera
from ..wire.contract import ServerStatus
from ..model.ensemble import scale_points
from ..errors import ProbeMDEError
from ..planning.grid import GridPlanner, exhaustive_grid
from .probing_loop import ProbingLoop
from ..planning import arm_touch_options, make_planner, needs_ensemble as _planner_needs_ensemble
from ..model.prediction import Prediction
from ..model.sparse import contacts_on_grid   # the server's and the planner's mapping of contacts, kept in one place

__all__ = ["LiveLoopSettings", "live_loop", "needs_ensemble", "with_inputs", "contacts_on_grid",
           "PendingPredictions"]


def _reachable(camera: PinholeCamera, arm: ArmConfig | tuple[ArmConfig, ...] | None):
    """allowed(prediction) for the loop: pixels an arm reaches in the predicted depth (None: no arm model)."""
    if arm is None:
        return None

    def allowed(prediction: Prediction) -> np.ndarray:
        h, w = np.shape(prediction.depth)
        return reachability_mask(camera.scaled(w, h), prediction.depth, arm)

    return allowed


@dataclass(frozen=True)
class LiveLoopSettings:
    """The planner node's parameters that shape its loop (``exhaustive_points`` > 0: exhaustive mode)."""

    strategy: str = "probemde"
    iterations: int = 5
    per_iteration: int = 5
    retries: int = 0
    epsilon_m2: float = 0.0
    exhaustive_points: int = 0
    exhaustive_batch: int = 25
    arm: ArmConfig | tuple[ArmConfig, ...] | None = None   # one arm or several (union); None: every pixel
    min_gain_m2_per_s: float = 0.0      # the gain stop (ProbingLoop); 0 = off


def needs_ensemble(settings: LiveLoopSettings) -> bool:
    """Whether the session's planner predicts itself (lookahead): the node then loads an ensemble and keeps the
    camera images, for :func:`with_inputs`."""
    return not settings.exhaustive_points and _planner_needs_ensemble(settings.strategy)


def live_loop(settings: LiveLoopSettings, prediction: Prediction, camera: PinholeCamera,
              generator: np.random.Generator, ensemble: Any = None) -> tuple[ProbingLoop, list[str]]:
    """The session's loop on the first prediction's grid, and notes for the log.

    Planners choose only what ``settings.arm`` (one arm, or any of several) reaches in each predicted depth, with
    the options for arm touches (each planner's arm_touch_options, as `probemde benchmark --probe arm`); one
    that predicts itself (:func:`needs_ensemble`) plans with ``ensemble``. In exhaustive mode the grid of about
    ``exhaustive_points`` pixels is laid over what the arms reach in ``prediction`` (the whole image if
    fewer are reachable) and sent ``exhaustive_batch`` at a time.
    """
    shape = np.shape(prediction.depth)
    cam = camera.scaled(shape[1], shape[0])
    allowed = _reachable(cam, settings.arm)
    if not settings.exhaustive_points:
        planner = make_planner(settings.strategy, **arm_touch_options(settings.strategy))   # the arms touch
        notes = []
        if planner.predicts_itself:
            if ensemble is None:
                raise ProbeMDEError(f"strategy '{settings.strategy}' plans with an ensemble; none was loaded")
            planner.bind(ensemble)
            if getattr(planner, "scores_with", None) == "surrogate":
                notes.append(f"{settings.strategy} scores its candidates with the ensemble's learned surrogate")
        return ProbingLoop(planner, shape, generator, iterations=settings.iterations,
                           per_iteration=settings.per_iteration, retries=settings.retries,
                           epsilon_m2=settings.epsilon_m2, allowed=allowed,
                           min_gain_m2_per_s=settings.min_gain_m2_per_s), notes
    notes = []
    mask = allowed(prediction) if allowed is not None else None
    if mask is None or mask.sum() < settings.exhaustive_points:
        if mask is not None:
            notes.append(f"only {int(mask.sum())} pixels reachable in the predicted depth; "
                         "laying the grid over the whole image")
        mask = np.ones(shape, dtype=bool)
    grid = exhaustive_grid(mask, settings.exhaustive_points)
    batch = settings.exhaustive_batch
    notes.append(f"exhaustive probing: {len(grid)} grid points in batches of {batch}")
    return ProbingLoop(GridPlanner(grid), shape, generator, iterations=math.ceil(len(grid) / batch),
                       per_iteration=batch, budget=len(grid)), notes


def with_inputs(prediction: Prediction, loop: ProbingLoop) -> Prediction:
    """``prediction`` with the loop's contacts as the MDE server gives them to its ensemble: on the grid of the
    camera image (``prediction.rgb``, from :class:`PendingPredictions`); unchanged without an image."""
    if prediction.rgb is None:
        return prediction
    h, w = np.shape(prediction.rgb)[:2]
    return dataclasses.replace(prediction, sparse_points=scale_points(loop.sparse_points, loop.image_size, (w, h)))


class PendingPredictions:
    """The MDE server's outputs (depth, variance, gradient images and its status) gathered per image stamp,
    since they arrive on separate topics in any order, with depth and variance brought to the gradient's grid;
    with ``rgb`` also the camera image of each stamp (part 'rgb', for planners that predict themselves), which
    becomes ``Prediction.rgb``."""

    PARTS = ("depth", "variance", "gradient")

    def __init__(self, rgb: bool = False) -> None:
        self.parts = self.PARTS + (("rgb",) if rgb else ())
        self.images: dict[int, dict[str, np.ndarray]] = {}
        self.status: dict[int, ServerStatus] = {}

    def add_image(self, stamp_ns: int, key: str, array: np.ndarray) -> None:
        self.images.setdefault(stamp_ns, {})[key] = array

    def add_status(self, status: ServerStatus) -> None:
        self.status[status.image_stamp_ns] = status

    def complete(self, stamp_ns: int) -> tuple[Prediction, ServerStatus] | None:
        """The prediction of ``stamp_ns`` and its status once every part arrived, else None."""
        parts, status = self.images.get(stamp_ns, {}), self.status.get(stamp_ns)
        if status is None or any(k not in parts for k in self.parts):
            return None
        return Prediction.from_server(parts["depth"], parts["variance"], status.u_total, parts["gradient"],
                                      parts.get("rgb")), status

    def latest(self) -> int | None:
        """The newest stamp with a status, if any."""
        return max(self.status) if self.status else None

    def forget(self, stamp_ns: int, older_too: bool = False) -> None:
        for store in (self.images, self.status):
            for s in [s for s in store if s == stamp_ns or (older_too and s < stamp_ns)]:
                del store[s]
