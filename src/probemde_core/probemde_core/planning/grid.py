"""Exhaustive probing (paper, "Physical Experiments"): a regular grid of about N pixels over what the arm
can reach, probed batch by batch in raster order -- the planner of ``probemde session --exhaustive N``."""
from __future__ import annotations

import math

import numpy as np

from ..errors import ProbeMDEError
from ..model.prediction import Prediction

__all__ = ["exhaustive_grid", "GridPlanner"]


def exhaustive_grid(mask: np.ndarray, n: int) -> np.ndarray:
    """About ``n`` distinct pixels (u, v) int64 of a regular square grid, centred, kept where ``mask`` is True.

    The spacing (>= 1 px) is chosen by bisection so the count is as close to ``n`` as the grid allows;
    a mask with at most ``n`` pixels gives all of them. Raster order.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ProbeMDEError(f"mask must be (H, W), got shape {mask.shape}")
    n = int(n)
    if n <= 0:
        raise ProbeMDEError(f"grid size must be positive, got {n}")
    h, w = mask.shape
    if mask.sum() <= n:
        v, u = np.nonzero(mask)
        return np.stack([u, v], axis=1).astype(np.int64)

    def grid(spacing: float) -> np.ndarray:
        axes = []
        for size in (w, h):
            k = math.floor((size - 1) / spacing)
            start = ((size - 1) - k * spacing) / 2.0
            axes.append(np.unique(np.rint(start + spacing * np.arange(k + 1)).astype(np.int64)))
        vv, uu = np.meshgrid(axes[1], axes[0], indexing="ij")
        keep = mask[vv, uu]
        return np.stack([uu[keep], vv[keep]], axis=1)

    lo, hi = 1.0, float(max(w, h))
    best = grid(lo)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        g = grid(mid)
        if abs(len(g) - n) < abs(len(best) - n) or (abs(len(g) - n) == abs(len(best) - n) and len(g) > len(best)):
            best = g
        if len(g) > n:
            lo = mid
        else:
            hi = mid
    return best.astype(np.int64)


class GridPlanner:
    """Sends a grid laid out in advance, in order, ``n`` points per call; the grid is not re-planned.

    Unlike the other planners it ignores the prediction and the per-call mask (the grid was laid
    over the allowed pixels when it was made) and sends every grid point once, even one a nearby
    contact already landed on, so the exhaustive set is the grid. Give the loop ``budget=len(grid)``.
    """

    name = "exhaustive"

    def __init__(self, grid: np.ndarray):
        self.grid = np.asarray(grid, dtype=np.int64).reshape(-1, 2)
        self.sent = 0

    def __len__(self) -> int:
        return len(self.grid)

    def select(self, prediction: Prediction, measured_mask: np.ndarray | None, n: int,
               generator: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """The next ``n`` grid points (n, 2) int64 (u, v)."""
        n = int(n)
        if n < 0 or self.sent + n > len(self.grid):
            raise ProbeMDEError(f"asked for {n} grid points but {len(self.grid) - self.sent} are left")
        out = self.grid[self.sent:self.sent + n]
        self.sent += n
        return out
