"""The closed probing loop (paper, "Problem Definition"): plan targets from a prediction, touch them,
add the contacts to the sparse set, repeat until the budget or the uncertainty threshold is met.

``ProbingLoop`` is the one place that owns the loop's rules; the benchmark, the exhaustive protocol
and the planner node all drive it, so the live session runs the algorithm the benchmark measures.
It holds no model and no sensor: the caller predicts and touches (docs/ARCHITECTURE.md). The rules:

* **touched set**: every target sent is marked as probed (a failed target is not chosen again), and so
  is the pixel where each contact landed (its (u, v) rounded onto the prediction's grid);
* **allowed pixels**: a planner chooses among free pixels (not probed) inside the allowed mask; when
  fewer than the batch size are allowed, it plans over every free pixel instead and the iteration
  records ``fallback=True``; when fewer free pixels are left than the batch needs, the batch shrinks,
  and with none left the loop stops (reason ``exhausted``);
* **budget**: an iteration is one prediction; it sends ``per_iteration`` targets. Failed targets are
  replaced from the same prediction up to ``retries`` times per iteration. Attempts and contacts are
  counted apart; ``budget`` caps the attempts (default: all that the iterations and retries allow),
  and a batch shrinks rather than pass it;
* **stop**: before planning an iteration the loop stops when ``iterations`` iterations are done
  (``budget``), the attempt budget is spent (``budget``), U_total <= ``epsilon`` (``epsilon``), or, with
  ``min_gain_m2_per_s`` > 0 (the epsilon-stop on cost), when the last iteration's fall of U_total per second
  of probing is below it (``gain``): the gain the next batch is predicted to bring is the last one's, an
  optimistic forecast since gains shrink as touches accumulate, so the rule stops late rather than early.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import nearest_pixel, rescale_uv
from ..errors import ProbeMDEError
from ..planning.base import AllowedMask, Planner
from ..model.prediction import Prediction

__all__ = ["ProbingLoop", "IterationRecord", "AllowedMask", "STOP_REASONS"]

#: why a loop stopped
STOP_REASONS = ("budget", "epsilon", "gain", "exhausted")


@dataclass
class IterationRecord:
    """What one iteration sent and got back (pixels on the prediction's grid)."""

    targets: list[np.ndarray] = field(default_factory=list)     # (n, 2) int64 (u, v) per batch sent
    contacts: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (m, 3) u, v, depth_m
    fallback: bool = False                                      # planned outside the allowed mask

    @property
    def pixels(self) -> np.ndarray:
        """Every target of the iteration, first batch first."""
        return np.concatenate(self.targets) if self.targets else np.zeros((0, 2), dtype=np.int64)

    @property
    def attempts(self) -> int:
        return int(sum(len(t) for t in self.targets))

    @property
    def failures(self) -> int:
        return self.attempts - len(self.contacts)


class ProbingLoop:
    """State of one probing session over one scene: probed pixels, sparse points, budget, stop reason.

    ``grid_shape`` (H, W) is the prediction's pixel grid; contacts arrive as (u, v, depth_m) on the grid
    of the image the ensemble is given, of size ``image_size`` (W, H; default: the prediction's grid).
    Drive it as: ``targets = next_targets(prediction)`` (None when done), touch them, then
    ``record(contacts)``, which returns replacement targets (retry) or None once the iteration is
    complete; then predict with ``sparse_points`` and call ``next_targets`` again.
    """

    def __init__(self, planner: Planner, grid_shape: tuple[int, int], generator: np.random.Generator, *,
                 iterations: int = 5, per_iteration: int = 5, budget: int | None = None, retries: int = 0,
                 epsilon_m2: float = 0.0, allowed: AllowedMask = None, image_size: tuple[int, int] | None = None,
                 min_gain_m2_per_s: float = 0.0):
        h, w = (int(x) for x in grid_shape)
        if h <= 0 or w <= 0:
            raise ProbeMDEError(f"grid shape must be positive, got {grid_shape}")
        if int(iterations) < 0 or int(per_iteration) <= 0 or int(retries) < 0:
            raise ProbeMDEError(f"need iterations >= 0, per_iteration >= 1 and retries >= 0, got {iterations}, "
                                f"{per_iteration} and {retries}")
        if not epsilon_m2 >= 0:
            raise ProbeMDEError(f"epsilon must be >= 0 m^2, got {epsilon_m2}")
        if not min_gain_m2_per_s >= 0:
            raise ProbeMDEError(f"the minimum gain must be >= 0 m^2/s, got {min_gain_m2_per_s}")
        self.planner, self.generator = planner, generator
        self.grid_shape = (h, w)
        self.image_size = (w, h) if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.iterations, self.per_iteration, self.retries = int(iterations), int(per_iteration), int(retries)
        self.budget = self.iterations * self.per_iteration * (1 + self.retries) if budget is None else int(budget)
        self.epsilon_m2 = float(epsilon_m2)
        self.min_gain_m2_per_s = float(min_gain_m2_per_s)
        self.gain_m2_per_s: list[float] = []      # per finished iteration with a known time: fall of U_total / s
        self._started: tuple[float, float | None] | None = None   # U_total and probing seconds at the last start
        self._allowed = allowed
        self.probed = np.zeros((h, w), dtype=bool)
        self.sparse_points = np.zeros((0, 3))
        self.history: list[IterationRecord] = []
        self.stop_reason: str | None = None
        self._prediction: Prediction | None = None       # of the iteration in progress
        self._mask: np.ndarray | None = None
        self._outstanding: np.ndarray | None = None      # targets sent, contacts not yet recorded
        self._retries_left = 0

    # ------------------------------------------------------------------ state

    @property
    def done(self) -> bool:
        return self.stop_reason is not None

    @property
    def iteration(self) -> int:
        """Iterations started so far."""
        return len(self.history)

    @property
    def attempts(self) -> int:
        return int(sum(r.attempts for r in self.history))

    @property
    def contacts(self) -> int:
        return int(len(self.sparse_points))

    @property
    def awaiting_contacts(self) -> bool:
        """True between sending targets and recording their contacts."""
        return self._outstanding is not None

    # ------------------------------------------------------------------ driving

    def next_targets(self, prediction: Prediction, probing_s: float | None = None) -> np.ndarray | None:
        """Start an iteration on ``prediction``: (n, 2) int64 target pixels, or None when the loop stops.

        ``probing_s``: the touch sensor's probing time so far [s] (cumulative); the gain stop needs it and
        skips an iteration whose time is unknown or did not grow.
        """
        if self._outstanding is not None:
            raise ProbeMDEError("the last targets' contacts were not recorded yet")
        if self.done:
            return None
        if tuple(np.shape(prediction.depth)) != self.grid_shape:
            raise ProbeMDEError(f"prediction is {np.shape(prediction.depth)}, the loop's grid is {self.grid_shape}")
        if self.iteration >= self.iterations or self.attempts >= self.budget:
            self.stop_reason = "budget"
            return None
        if float(prediction.u_total) <= self.epsilon_m2:
            self.stop_reason = "epsilon"
            return None
        if self._gain_too_low(float(prediction.u_total), probing_s):
            self.stop_reason = "gain"
            return None
        allowed = self._allowed(prediction) if callable(self._allowed) else self._allowed
        self._prediction = prediction
        self._mask = None if allowed is None else np.asarray(allowed, dtype=bool)
        self._retries_left = self.retries
        self.history.append(IterationRecord())
        targets = self._plan(min(self.per_iteration, self.budget - self.attempts))
        if targets is None:
            self.history.pop()
            self.stop_reason = "exhausted"
        return targets

    def _gain_too_low(self, u_total: float, probing_s: float | None) -> bool:
        """Record the last iteration's gain per second; True when the gain stop applies to it."""
        last, self._started = self._started, (u_total, None if probing_s is None else float(probing_s))
        if last is None or last[1] is None or probing_s is None or not probing_s > last[1]:
            return False
        gain = (last[0] - u_total) / (float(probing_s) - last[1])
        self.gain_m2_per_s.append(gain)
        return self.min_gain_m2_per_s > 0 and gain < self.min_gain_m2_per_s

    def record(self, contacts: np.ndarray) -> np.ndarray | None:
        """Record the contacts (m, 3) (u, v, depth_m) of the targets sent; replacement targets or None.

        Rows with a non-finite value or depth <= 0 are failed touches and are dropped.
        """
        if self._outstanding is None:
            raise ProbeMDEError("no targets are waiting for contacts")
        c = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
        c = c[np.isfinite(c).all(axis=1) & (c[:, 2] > 0)]
        if len(c) > len(self._outstanding):
            raise ProbeMDEError(f"{len(c)} contacts recorded for {len(self._outstanding)} targets")
        sent, self._outstanding = self._outstanding, None
        rows, cols = self.grid_pixels(c[:, :2])
        self.probed[rows, cols] = True
        rec = self.history[-1]
        rec.contacts = np.concatenate([rec.contacts, c])
        self.sparse_points = np.concatenate([self.sparse_points, c])
        failed = len(sent) - len(c)
        if failed == 0 or self._retries_left == 0:
            return None
        self._retries_left -= 1
        return self._plan(min(failed, self.budget - self.attempts))

    def _plan(self, n: int) -> np.ndarray | None:
        """Ask the planner for ``n`` targets under the allowed-pixel rule; None when nothing is free."""
        free = ~self.probed
        n = min(int(n), int(free.sum()))
        if n <= 0:
            return None
        mask = self._mask
        if mask is not None and int((mask & free).sum()) < n:
            mask = None
            self.history[-1].fallback = True
        targets = self.planner.select(self._prediction, self.probed, n, self.generator, mask=mask)
        targets = np.asarray(targets, dtype=np.int64).reshape(-1, 2)
        self.probed[targets[:, 1], targets[:, 0]] = True
        self.history[-1].targets.append(targets)
        self._outstanding = targets
        return targets

    def grid_pixels(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) on the prediction's grid of continuous (u, v) on the image grid, clipped inside."""
        h, w = self.grid_shape
        return nearest_pixel(rescale_uv(uv, self.image_size, (w, h)), w, h)
