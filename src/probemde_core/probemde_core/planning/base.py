"""What every planner shares: the free-pixel map, the base class with the rules' checks, and the pixel distances
the spacing planners keep. Apart from planners.py so that planners in other modules (lookahead.py) subclass the
base while planners.make_planner builds them, without an import cycle."""
from __future__ import annotations

from typing import Callable, Union

import cv2
import numpy as np

from ..errors import ProbeMDEError
from ..model.prediction import Prediction

#: allowed pixels: a fixed (H, W) mask, one computed from each prediction, or None (every pixel)
AllowedMask = Union[np.ndarray, Callable[[Prediction], Union[np.ndarray, None]], None]

__all__ = ["free_pixels", "spaced_indices"]


def free_pixels(shape: tuple[int, int], measured_mask: np.ndarray | None, *masks: np.ndarray | None) -> np.ndarray:
    """Boolean (H, W) map of pixels a planner may choose: not measured and allowed by every given mask."""
    free = np.ones(shape, dtype=bool)
    for name, m in (("measured_mask", measured_mask),) + tuple(("mask", m) for m in masks):
        if m is None:
            continue
        m = np.asarray(m)
        if m.shape != tuple(shape):
            raise ProbeMDEError(f"{name} has shape {m.shape}, the prediction is {tuple(shape)}")
        m = m.astype(bool)
        free &= ~m if name == "measured_mask" else m
    return free


def _pixels_of(flat_index: np.ndarray, width: int) -> np.ndarray:
    """Flat raster indices -> (N, 2) int64 pixels (u, v)."""
    flat_index = np.asarray(flat_index, dtype=np.int64)
    return np.stack([flat_index % width, flat_index // width], axis=1)


def _distance_px(measured: np.ndarray) -> np.ndarray:
    """(H, W) Euclidean distance in pixels to the nearest measured pixel (inf when none is measured)."""
    if not measured.any():
        return np.full(measured.shape, np.inf)
    return cv2.distanceTransform((~measured).astype(np.uint8), cv2.DIST_L2, 5).astype(np.float64)


def _away_from(distance: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """``distance`` updated with one more pick at ``pixel`` (u, v)."""
    vv, uu = np.indices(distance.shape)
    return np.minimum(distance, np.hypot(uu - pixel[0], vv - pixel[1]))


def spaced_points(free: np.ndarray, measured: np.ndarray, n: int, radius_px: float,
                  generator: np.random.Generator) -> np.ndarray:
    """(n, 2) pixels (u, v) drawn one by one uniformly among the free pixels farther than ``radius_px`` from every
    measured pixel and earlier pick (spaced_indices: the radius halves while none is)."""
    distance = _distance_px(measured)
    out = np.empty((n, 2), dtype=np.int64)
    avail = np.asarray(free, dtype=bool).copy()
    for i in range(n):                       # n picks (5 per iteration), each vectorised over the image
        idx = spaced_indices(avail, distance, radius_px)
        out[i] = _pixels_of(generator.choice(idx, size=1), avail.shape[1])[0]
        avail[out[i, 1], out[i, 0]] = False
        distance = _away_from(distance, out[i])
    return out


def farthest_points(free: np.ndarray, measured: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) pixels (u, v) of a farthest-point (maximin) design over ``free``: each the free pixel farthest from
    every measured pixel and earlier pick; with nothing measured the first is the free pixel nearest the centroid
    of the free pixels. Ties: raster order."""
    distance = _distance_px(measured)
    out = np.empty((n, 2), dtype=np.int64)
    avail = np.asarray(free, dtype=bool).copy()
    for i in range(n):
        idx = np.flatnonzero(avail)
        if np.isinf(distance).all():
            uv = _pixels_of(idx, avail.shape[1]).astype(np.float64)
            score = -np.hypot(*(uv - uv.mean(axis=0)).T)
        else:
            score = distance.reshape(-1)[idx]
        out[i] = _pixels_of(idx[[int(np.argmax(score))]], avail.shape[1])[0]
        avail[out[i, 1], out[i, 0]] = False
        distance = _away_from(distance, out[i])
    return out


def spaced_indices(avail: np.ndarray, distance: np.ndarray, radius_px: float) -> np.ndarray:
    """Flat indices of the available entries farther than ``radius_px`` from everything measured or picked;
    the radius halves (then drops to 0) while none is, so some available entry always qualifies."""
    avail, distance = np.asarray(avail, dtype=bool).reshape(-1), np.asarray(distance).reshape(-1)
    r = radius_px
    while True:
        idx = np.flatnonzero(avail & (distance > r))
        if len(idx) or r <= 0:
            break
        r = r / 2 if r > 0.5 else 0.0
    return idx if len(idx) else np.flatnonzero(avail)


class _BasePlanner:
    """Shared checks: the free-pixel map, the count, and the output format."""

    name = "base"

    def __init__(self, mask: np.ndarray | None = None):
        self.mask = None if mask is None else np.asarray(mask, dtype=bool)

    def select(self, prediction: Prediction, measured_mask: np.ndarray | None, n: int,
               generator: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """The next ``n`` probe pixels (n, 2) int64 (u, v), all free and distinct."""
        shape = tuple(np.shape(prediction.depth))
        if len(shape) != 2:
            raise ProbeMDEError(f"prediction depth must be (H, W), got shape {shape}")
        n = int(n)
        if n < 0:
            raise ProbeMDEError(f"number of probe points must be >= 0, got {n}")
        free = free_pixels(shape, measured_mask, self.mask, mask)
        n_free = int(free.sum())
        if n > n_free:
            raise ProbeMDEError(f"{self.name}: asked for {n} probe points but only {n_free} pixels are free "
                                "(not yet measured and allowed by the mask)")
        if n == 0:
            return np.zeros((0, 2), dtype=np.int64)
        measured = np.zeros(shape, dtype=bool) if measured_mask is None else np.asarray(measured_mask, dtype=bool)
        pixels = self._select(prediction, free, n, generator, measured)
        return np.asarray(pixels, dtype=np.int64).reshape(n, 2)

    def _select(self, prediction: Prediction, free: np.ndarray, n: int, generator: np.random.Generator,
                measured: np.ndarray) -> np.ndarray:
        raise NotImplementedError
