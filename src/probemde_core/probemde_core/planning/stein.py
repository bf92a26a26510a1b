"""What the paper's SVGD planners share (Stein Variance, ProbeMDE): a smooth density over the image from a score
map, SVGD particles over it, and their rounding to free pixels.

SVGD planners (``stein_variance``, ``probemde``) turn a non-negative score map into a smooth
density for SVGD (see ``DensityField``): zero it on non-free pixels and within
``exclusion_radius`` of every measured pixel (the per-iteration SVGD has no memory of earlier
probes otherwise, and the ensemble's gradient barely drops next to a touch), blur it with a
Gaussian of ``smoothing_sigma`` (a fraction of the image size), normalise it to sum to one, mix in
a uniform ``floor`` share (so log p is finite everywhere), and read log p and its gradient at
continuous particle positions by bilinear interpolation. n particles start at pixels drawn from p
(with sub-pixel jitter), move for ``iterations`` SVGD steps of ``step_size`` with AdaGrad and the
median-heuristic bandwidth in unconstrained logit coordinates of the image (``boundary='logit'``;
with 'clamp' they move in image units, 1 = the longer image side, clamped inside the image, which
piles particles on the border when the density is flat), and are rounded to pixels; a particle
whose pixel is taken or not free moves to the nearest free pixel, particles in high density
choosing first.
"""
from __future__ import annotations

from typing import ClassVar

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..errors import ProbeMDEError
from ..model.prediction import Prediction
from .base import Planner
from .pixels import distance_px, finite_or, pixels_of
from .svgd import run_svgd


class DensityField:
    """A smooth density over the image from a non-negative score map: p, log p and grad log p.

    Coordinates are image units z = (u, v) / s with s = max(W, H) - 1, so step sizes and
    bandwidths do not depend on the resolution.
    """

    def __init__(self, score: np.ndarray, free: np.ndarray, smoothing_sigma: float, floor: float,
                 power: float = 1.0):
        h, w = score.shape
        self.height, self.width = h, w
        self.scale = float(max(max(w, h) - 1, 1))
        m = np.clip(finite_or(score, 0.0), 0.0, None) * free
        if power != 1.0:
            m = m ** power
        sigma_px = smoothing_sigma * self.scale
        if sigma_px > 0:
            m = cv2.GaussianBlur(m, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px, borderType=cv2.BORDER_REFLECT)
        total = m.sum()
        uniform = np.full_like(m, 1.0 / m.size)
        p = uniform if not total > 0 else (1.0 - floor) * (m / total) + floor * uniform
        self.p = p
        log_p = np.log(p)
        # d log p / du, d log p / dv in pixel units, then per image unit
        dv, du = np.gradient(log_p) if min(h, w) > 1 else (np.zeros_like(log_p), np.zeros_like(log_p))
        field = np.stack([du, dv]) * self.scale
        self._field = torch.from_numpy(field[None]).to(torch.float64)  # (1, 2, H, W)
        # z (image units) -> grid_sample's [-1, 1] coordinates, and the clamp box
        self._to_grid = torch.tensor([2.0 * self.scale / max(w - 1, 1), 2.0 * self.scale / max(h - 1, 1)],
                                     dtype=torch.float64)
        self._hi = torch.tensor([(w - 1) / self.scale, (h - 1) / self.scale], dtype=torch.float64)
        self._lo = torch.zeros(2, dtype=torch.float64)

    def grad_log_p(self, z: torch.Tensor) -> torch.Tensor:
        """grad_z log p at particles z (N, 2) in image units, by bilinear interpolation."""
        grid = (z * self._to_grid - 1.0)[None, None]  # (1, 1, N, 2)
        out = F.grid_sample(self._field, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out[0, :, 0, :].T

    def clamp(self, z: torch.Tensor) -> torch.Tensor:
        """Keep particles inside the image (pixel centres 0..W-1, 0..H-1)."""
        return torch.maximum(torch.minimum(z, self._hi), self._lo)

    # Unconstrained coordinates y: z = lo + (hi - lo) * sigmoid(y), with lo/hi the outer pixel edges.
    # SVGD on a box with clamping piles particles on the border (repulsion pushes them out, nothing
    # pushes back); in y the box is all of R^2 and the change of variables adds the term
    # log|dz/dy| that keeps particles inside, so y-particles map back to samples of p.

    def _box(self) -> tuple[torch.Tensor, torch.Tensor]:
        half_pixel = 0.5 / self.scale
        return self._lo - half_pixel, self._hi - self._lo + 2 * half_pixel

    def to_unconstrained(self, z: torch.Tensor) -> torch.Tensor:
        lo, span = self._box()
        return torch.logit(((torch.as_tensor(z, dtype=torch.float64) - lo) / span).clamp(1e-6, 1 - 1e-6))

    def from_unconstrained(self, y: torch.Tensor) -> torch.Tensor:
        lo, span = self._box()
        return lo + span * torch.sigmoid(y)

    def grad_log_p_unconstrained(self, y: torch.Tensor) -> torch.Tensor:
        """grad_y of log p(z(y)) + log|dz/dy|, the density of y whose image under z(y) is p."""
        _, span = self._box()
        s = torch.sigmoid(y)
        return self.grad_log_p(self.from_unconstrained(y)) * span * s * (1 - s) + (1 - 2 * s)


def _snap_to_free(uv: np.ndarray, free: np.ndarray, priority: np.ndarray) -> np.ndarray:
    """Round continuous (u, v) to distinct free pixels: a taken/non-free pixel goes to the nearest free one.

    Points are placed in order of decreasing ``priority`` (ties: input order); the nearest free
    pixel is found by a vectorised search over the free pixels (ties: raster order). The loop runs
    over the n requested points only.
    """
    h, w = free.shape
    r = np.rint(uv).astype(np.int64)
    r[:, 0] = np.clip(r[:, 0], 0, w - 1)
    r[:, 1] = np.clip(r[:, 1], 0, h - 1)
    avail = free.copy()
    free_idx = np.flatnonzero(free)
    free_uv = pixels_of(free_idx, w).astype(np.float64)
    taken = np.zeros(len(free_idx), dtype=bool)
    out = np.empty_like(r)
    for i in np.argsort(-priority, kind="stable"):
        u, v = r[i]
        if avail[v, u]:
            chosen = v * w + u
        else:
            d2 = (free_uv[:, 0] - uv[i, 0]) ** 2 + (free_uv[:, 1] - uv[i, 1]) ** 2
            d2[taken] = np.inf
            chosen = free_idx[int(np.argmin(d2))]
        avail.flat[chosen] = False
        taken[np.searchsorted(free_idx, chosen)] = True
        out[i] = (chosen % w, chosen // w)
    return out


class SteinPlanner(Planner):
    """SVGD particles over a density made from a score map (Stein Variance, ProbeMDE).

    ``target`` (a subclass's): 'variance' (Stein Variance: p proportional to U) or 'negative_gradient'
    (ProbeMDE: p proportional to max(-dU_total/dS, 0), where measuring reduces U_total most).

    Defaults (see module docstring): smoothing_sigma=0.01 (image units; ~0.6 px at 64 px),
    floor=0.1 (uniform share of probability), power=0.5 (p proportional to score**power),
    iterations=100, step_size=0.04 (AdaGrad, per step in the particles' coordinates), bandwidth=None
    (median heuristic), init='sample' (from p) or 'uniform' (over free pixels), boundary='logit'
    (or 'clamp'), exclusion_radius=0.15 (image units; ~9.5 px at 64 px), chosen on validation scenes
    (docs/BENCHMARKS.md has the sweep and the test block it spent).
    """

    target: ClassVar[str] = ""

    def __init__(self, mask: np.ndarray | None = None, *, smoothing_sigma: float = 0.01,
                 floor: float = 0.1, power: float = 0.5, iterations: int = 100, step_size: float = 0.04,
                 bandwidth: float | None = None, init: str = "sample", boundary: str = "logit",
                 exclusion_radius: float = 0.15):
        super().__init__(mask)
        if self.target not in ("variance", "negative_gradient"):
            raise ProbeMDEError(f"unknown SVGD target '{self.target}' (expected variance or negative_gradient)")
        if not smoothing_sigma >= 0:
            raise ProbeMDEError(f"smoothing_sigma must be >= 0, got {smoothing_sigma}")
        if not 0.0 < floor <= 1.0:
            raise ProbeMDEError(f"floor must be in (0, 1], got {floor}")
        if not power > 0:
            raise ProbeMDEError(f"power must be positive, got {power}")
        if int(iterations) < 0:
            raise ProbeMDEError(f"iterations must be >= 0, got {iterations}")
        if not step_size > 0:
            raise ProbeMDEError(f"step_size must be positive, got {step_size}")
        if bandwidth is not None and not bandwidth > 0:
            raise ProbeMDEError(f"bandwidth must be positive (or None for the median heuristic), got {bandwidth}")
        if init not in ("sample", "uniform"):
            raise ProbeMDEError(f"init must be 'sample' or 'uniform', got '{init}'")
        self.smoothing_sigma, self.floor, self.power = float(smoothing_sigma), float(floor), float(power)
        self.iterations, self.step_size = int(iterations), float(step_size)
        self.bandwidth = None if bandwidth is None else float(bandwidth)
        self.init = init
        if boundary not in ("clamp", "logit"):
            raise ProbeMDEError(f"boundary must be 'clamp' or 'logit', got '{boundary}'")
        self.boundary = boundary
        if not exclusion_radius >= 0:
            raise ProbeMDEError(f"exclusion_radius must be >= 0, got {exclusion_radius}")
        self.exclusion_radius = float(exclusion_radius)

    def score_map(self, prediction: Prediction) -> np.ndarray:
        if self.target == "variance":
            return finite_or(prediction.variance, 0.0)
        return -finite_or(prediction.gradient, 0.0)

    def density(self, prediction: Prediction, free: np.ndarray,
                measured: np.ndarray | None = None) -> DensityField:
        score = self.score_map(prediction)
        if score.shape != free.shape:
            raise ProbeMDEError(f"{self.target} map has shape {score.shape}, depth is {free.shape}")
        support = free
        if self.exclusion_radius > 0 and measured is not None and measured.any():
            radius_px = self.exclusion_radius * (max(free.shape) - 1)
            support = free & (distance_px(measured) > radius_px)
        return DensityField(score, support, self.smoothing_sigma, self.floor, self.power)

    def _select(self, prediction, free, n, generator, measured):
        field = self.density(prediction, free, measured)
        idx = np.flatnonzero(free)
        if self.init == "sample":
            weights = field.p.reshape(-1)[idx]
            start = generator.choice(idx, size=n, replace=False, p=weights / weights.sum())
        else:
            start = generator.choice(idx, size=n, replace=False)
        uv0 = pixels_of(start, free.shape[1]) + generator.uniform(-0.5, 0.5, size=(n, 2))
        z0 = torch.from_numpy(uv0 / field.scale)
        if self.boundary == "logit":
            y = run_svgd(field.to_unconstrained(z0), field.grad_log_p_unconstrained, self.iterations,
                         self.step_size, bandwidth=self.bandwidth, adagrad=True)
            z = field.clamp(field.from_unconstrained(y))
        else:
            z = run_svgd(z0, field.grad_log_p, self.iterations, self.step_size,
                         bandwidth=self.bandwidth, adagrad=True, project=field.clamp)
        uv = z.numpy() * field.scale
        r = np.clip(np.rint(uv).astype(np.int64), 0, [free.shape[1] - 1, free.shape[0] - 1])
        priority = field.p[r[:, 1], r[:, 0]]
        return _snap_to_free(uv, free, priority)
