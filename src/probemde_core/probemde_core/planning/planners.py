"""Probe-point selection: the paper's ProbeMDE planner (SVGD over the negated uncertainty gradient),
its four baselines (random, greedy variance, Stein variance, greedy gradient), and two coverage baselines
that look at no uncertainty (spaced random, farthest point) -- the strongest uncertainty-free designs; the
look-ahead planner (beyond the paper, lookahead.py) scores candidates by hallucinated touches.

Every planner has one method, ``select(prediction, measured_mask, n, generator, mask=None)``,
which returns an (n, 2) int64 array of pixels (u, v) = (column, row). The rules hold for all:

* a pixel is *free* when it lies in the image, is not in ``measured_mask`` (already touched),
  and is True in the optional ``mask`` of allowed pixels (e.g. valid depth or reachable by the
  arm). ``mask`` can be given to the constructor (``make_planner(name, mask=M)``, applies to
  every call) and/or to ``select`` (applies to that call); when both are given a pixel must be
  allowed by both;
* only free pixels are returned, never a duplicate; asking for more points than there are free
  pixels raises ProbeMDEError;
* the result depends only on the inputs and the numpy ``generator`` (same seed -> same pixels).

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

import inspect
from typing import Iterable, Protocol

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..wire.contract import PLANNER_NAMES
from ..errors import ProbeMDEError
from .lookahead import LookaheadPlanner
from .base import _BasePlanner, _distance_px, _pixels_of, farthest_points, free_pixels, spaced_points
from ..model.prediction import Prediction
from .svgd import run_svgd
from ..validation import INT64_MAX, is_int, is_number, shown


__all__ = ["PLANNER_NAMES", "Planner", "make_planner", "free_pixels", "DensityField", "RandomPlanner",
           "SpacedRandomPlanner", "FarthestPointPlanner", "GreedyPlanner", "SteinPlanner", "LookaheadPlanner",
           "planner_options", "needs_ensemble", "ARM_TOUCH_OPTIONS", "arm_touch_options",
           "with_arm_touch_options"]


class Planner(Protocol):
    name: str

    def select(self, prediction: Prediction, measured_mask: np.ndarray | None, n: int,
               generator: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray: ...


def _finite_or(x: np.ndarray, fill: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.where(np.isfinite(x), x, fill)


class RandomPlanner(_BasePlanner):
    """Random Selection: n free pixels uniformly at random, without replacement."""

    name = "random"

    def _select(self, prediction, free, n, generator, measured):
        idx = np.flatnonzero(free)
        return _pixels_of(generator.choice(idx, size=n, replace=False), free.shape[1])


class SpacedRandomPlanner(_BasePlanner):
    """Spaced random (coverage baseline, no uncertainty): uniform among free pixels farther than
    ``exclusion_radius`` (image units, as the SVGD planners' default) from every measured pixel and every
    earlier pick of the batch; the radius halves whenever no such pixel is left."""

    name = "spaced_random"

    def __init__(self, mask: np.ndarray | None = None, *, exclusion_radius: float = 0.15):
        super().__init__(mask)
        if not exclusion_radius >= 0:
            raise ProbeMDEError(f"exclusion_radius must be >= 0, got {exclusion_radius}")
        self.exclusion_radius = float(exclusion_radius)

    def _select(self, prediction, free, n, generator, measured):
        return spaced_points(free, measured, n, self.exclusion_radius * (max(free.shape) - 1), generator)


class FarthestPointPlanner(_BasePlanner):
    """Farthest-point (maximin) design (coverage baseline, no uncertainty, deterministic): each pick is the
    free pixel farthest from every measured pixel and earlier pick; with nothing measured the first is the
    free pixel nearest the centroid of the free pixels. Ties: raster order."""

    name = "farthest_point"

    def _select(self, prediction, free, n, generator, measured):
        return farthest_points(free, measured, n)


class GreedyPlanner(_BasePlanner):
    """Greedy Variance / Greedy Gradient: the n free pixels with the highest score (ties: raster order)."""

    def __init__(self, score: str, mask: np.ndarray | None = None):
        super().__init__(mask)
        if score not in ("variance", "gradient_magnitude"):
            raise ProbeMDEError(f"unknown greedy score '{score}'")
        self.score = score
        self.name = "greedy_variance" if score == "variance" else "greedy_gradient"

    def score_map(self, prediction: Prediction) -> np.ndarray:
        if self.score == "variance":
            return _finite_or(prediction.variance, -np.inf)
        return _finite_or(np.abs(np.asarray(prediction.gradient, dtype=np.float64)), -np.inf)

    def _select(self, prediction, free, n, generator, measured):
        score = self.score_map(prediction)
        if score.shape != free.shape:
            raise ProbeMDEError(f"{self.score} map has shape {score.shape}, depth is {free.shape}")
        idx = np.flatnonzero(free)
        order = np.argsort(-score.reshape(-1)[idx], kind="stable")[:n]
        return _pixels_of(idx[order], free.shape[1])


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
        m = np.clip(_finite_or(score, 0.0), 0.0, None) * free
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
    free_uv = _pixels_of(free_idx, w).astype(np.float64)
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


class SteinPlanner(_BasePlanner):
    """SVGD particles over a density made from a score map (Stein Variance, ProbeMDE).

    ``target``: 'variance' (Stein Variance: p proportional to U) or 'negative_gradient'
    (ProbeMDE: p proportional to max(-dU_total/dS, 0), where measuring reduces U_total most).

    Defaults (see module docstring): smoothing_sigma=0.01 (image units; ~0.6 px at 64 px),
    floor=0.1 (uniform share of probability), power=0.5 (p proportional to score**power),
    iterations=100, step_size=0.04 (AdaGrad, per step in the particles' coordinates), bandwidth=None
    (median heuristic), init='sample' (from p) or 'uniform' (over free pixels), boundary='logit'
    (or 'clamp'), exclusion_radius=0.15 (image units; ~9.5 px at 64 px). smoothing_sigma, floor,
    power, exclusion_radius, boundary and step_size were chosen on validation scenes 100000-100023
    and confirmed on 100100-100199 with the shipped ensemble (docs/BENCHMARKS.md has the sweep). They
    were chosen *after* the first planner lost on test scenes 200000-200049, which were then used again:
    that block is no longer held out (docs/BENCHMARKS.md, "Test blocks used").
    """

    def __init__(self, target: str, mask: np.ndarray | None = None, *, smoothing_sigma: float = 0.01,
                 floor: float = 0.1, power: float = 0.5, iterations: int = 100, step_size: float = 0.04,
                 bandwidth: float | None = None, init: str = "sample", boundary: str = "logit",
                 exclusion_radius: float = 0.15):
        super().__init__(mask)
        if target not in ("variance", "negative_gradient"):
            raise ProbeMDEError(f"unknown SVGD target '{target}' (expected variance or negative_gradient)")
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
        self.target = target
        self.name = "stein_variance" if target == "variance" else "probemde"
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
            return _finite_or(prediction.variance, 0.0)
        return -_finite_or(prediction.gradient, 0.0)

    def density(self, prediction: Prediction, free: np.ndarray,
                measured: np.ndarray | None = None) -> DensityField:
        score = self.score_map(prediction)
        if score.shape != free.shape:
            raise ProbeMDEError(f"{self.target} map has shape {score.shape}, depth is {free.shape}")
        support = free
        if self.exclusion_radius > 0 and measured is not None and measured.any():
            radius_px = self.exclusion_radius * (max(free.shape) - 1)
            support = free & (_distance_px(measured) > radius_px)
        return DensityField(score, support, self.smoothing_sigma, self.floor, self.power)

    def _select(self, prediction, free, n, generator, measured):
        field = self.density(prediction, free, measured)
        idx = np.flatnonzero(free)
        if self.init == "sample":
            weights = field.p.reshape(-1)[idx]
            start = generator.choice(idx, size=n, replace=False, p=weights / weights.sum())
        else:
            start = generator.choice(idx, size=n, replace=False)
        uv0 = _pixels_of(start, free.shape[1]) + generator.uniform(-0.5, 0.5, size=(n, 2))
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


#: planner options for touches the simulated or real arms measure (`probemde benchmark --probe arm`, the live
#: session), chosen on validation scenes with the arms (docs/BENCHMARKS.md) and kept whatever the defaults for
#: ideal touches are (look-ahead's relative objective is the default for those too)
ARM_TOUCH_OPTIONS: dict[str, dict] = {"lookahead": {"relative": True}}


def arm_touch_options(name: str) -> dict:
    """``make_planner(name, ...)`` options for arm touches (ARM_TOUCH_OPTIONS; empty for most planners)."""
    _entry(name)
    return dict(ARM_TOUCH_OPTIONS.get(name, {}))


def with_arm_touch_options(planner_config: dict[str, dict], strategies: Iterable[str]) -> dict[str, dict]:
    """``planner_config`` (strategy -> options) with each planner's arm-touch options under the ones it gives."""
    out = {n: dict(o) for n, o in planner_config.items()}
    for n in strategies:
        if n in PLANNER_NAMES and arm_touch_options(n):
            out[n] = {**arm_touch_options(n), **out.get(n, {})}
    return out


#: name -> (class, the arguments that make it that planner); one entry per PLANNER_NAMES
_REGISTRY: dict[str, tuple[type, dict]] = {
    "random": (RandomPlanner, {}), "spaced_random": (SpacedRandomPlanner, {}),
    "farthest_point": (FarthestPointPlanner, {}), "greedy_variance": (GreedyPlanner, {"score": "variance"}),
    "stein_variance": (SteinPlanner, {"target": "variance"}),
    "greedy_gradient": (GreedyPlanner, {"score": "gradient_magnitude"}),
    "probemde": (SteinPlanner, {"target": "negative_gradient"}), "lookahead": (LookaheadPlanner, {}),
}


def _entry(name: str) -> tuple[type, dict]:
    if name not in _REGISTRY:
        raise ProbeMDEError(f"unknown planner '{name}' (expected one of {', '.join(PLANNER_NAMES)})")
    return _REGISTRY[name]


def planner_options(name: str) -> list[str]:
    """The keyword options ``make_planner(name, ...)`` accepts."""
    cls, fixed = _entry(name)
    return [p for p in inspect.signature(cls.__init__).parameters if p != "self" and p not in fixed]


def needs_ensemble(name: str) -> bool:
    """Whether planner ``name`` predicts with an ensemble of its own (``bind`` one before it selects)."""
    return hasattr(_entry(name)[0], "bind")


def make_planner(name: str, **config) -> Planner:
    """The planner called ``name`` (one of PLANNER_NAMES) with its options, e.g. mask=, step_size=."""
    allowed = planner_options(name)
    unknown = sorted(set(config) - set(allowed))
    if unknown:
        raise ProbeMDEError(f"planner '{name}' has no option {', '.join(unknown)} "
                            f"(options: {', '.join(allowed)})")
    cls, fixed = _entry(name)
    for key, value in config.items():
        _check_option(name, inspect.signature(cls.__init__).parameters[key], value)
    return cls(**fixed, **config)


#: what an option's default says its values must be: (test, what to call it)
_OPTION_KINDS = {bool: (lambda v: isinstance(v, bool), "true or false"),
                 int: (is_int, "an integer"), float: (is_number, "a finite number"),
                 str: (lambda v: isinstance(v, str), "a string")}


def _check_option(planner: str, param: inspect.Parameter, value: object) -> None:
    """ProbeMDEError naming the option when ``value`` is not of the kind its default is (a finite number for a
    float, an int for an int, ...; None or a finite number for an optional float). Options without a scalar
    default (masks, ensembles) are the callers' own objects and pass."""
    default = param.default
    kind = type(default) if type(default) in _OPTION_KINDS else (
        float if default is None and "float" in str(param.annotation) else None)
    if kind is None or (default is None and value is None):
        return
    test, what = _OPTION_KINDS[kind]
    if not test(value) or (kind is int and abs(int(value)) > INT64_MAX):
        raise ProbeMDEError(f"planner '{planner}' option {param.name} = {shown(value)} is not {what} "
                            f"(default {default!r})")
