"""Pixel bookkeeping every planner shares: the free-pixel map, raster indices, distances to measured pixels, and
the spaced and farthest-point designs the coverage planners and look-ahead's candidate pools draw."""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import ProbeMDEError

__all__ = ["free_pixels", "pixels_of", "distance_px", "spaced_points", "farthest_points", "spaced_indices",
           "finite_or"]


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


def finite_or(x: np.ndarray, fill: float) -> np.ndarray:
    """``x`` as float64 with its non-finite entries replaced by ``fill``."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(np.isfinite(x), x, fill)


def pixels_of(flat_index: np.ndarray, width: int) -> np.ndarray:
    """Flat raster indices -> (N, 2) int64 pixels (u, v)."""
    flat_index = np.asarray(flat_index, dtype=np.int64)
    return np.stack([flat_index % width, flat_index // width], axis=1)


def distance_px(measured: np.ndarray) -> np.ndarray:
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
    distance = distance_px(measured)
    out = np.empty((n, 2), dtype=np.int64)
    avail = np.asarray(free, dtype=bool).copy()
    for i in range(n):                       # n picks (5 per iteration), each vectorised over the image
        idx = spaced_indices(avail, distance, radius_px)
        out[i] = pixels_of(generator.choice(idx, size=1), avail.shape[1])[0]
        avail[out[i, 1], out[i, 0]] = False
        distance = _away_from(distance, out[i])
    return out


def farthest_points(free: np.ndarray, measured: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) pixels (u, v) of a farthest-point (maximin) design over ``free``: each the free pixel farthest from
    every measured pixel and earlier pick; with nothing measured the first is the free pixel nearest the centroid
    of the free pixels. Ties: raster order."""
    distance = distance_px(measured)
    out = np.empty((n, 2), dtype=np.int64)
    avail = np.asarray(free, dtype=bool).copy()
    for i in range(n):
        idx = np.flatnonzero(avail)
        if np.isinf(distance).all():
            uv = pixels_of(idx, avail.shape[1]).astype(np.float64)
            score = -np.hypot(*(uv - uv.mean(axis=0)).T)
        else:
            score = distance.reshape(-1)[idx]
        out[i] = pixels_of(idx[[int(np.argmax(score))]], avail.shape[1])[0]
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
