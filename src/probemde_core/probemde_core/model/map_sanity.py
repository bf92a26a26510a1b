"""Whether a prediction is a map the arm may trust: how far it disagrees with the touches it was given, and how
much less sure the touches made the ensemble (its U_total against that of the same image without touches).

A prediction that runs away from its own touches, or whose uncertainty grows when true depths are added, is a map
the tube-body check should not rely on; ``MapSanity.problem`` names the limit it fails. Pure: the MDE server
computes the figure per prediction and publishes it in its status, the arm driver refuses a map that fails it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import rescale_uv
from ..errors import ProbeMDEError
from .prediction import Prediction

#: the largest U ratio reported (a zero-touch U_total of 0 with touches that raise it has no finite ratio)
MAX_U_RATIO = 1e12
#: the largest touch residual reported (a non-positive predicted depth at a touched pixel is infinitely far off)
MAX_TOUCH_RESIDUAL = 1e3


@dataclass(frozen=True)
class MapSanityLimits:
    """What a trusted map is: its median touch residual at most ``max_touch_residual`` (the median, not the
    largest: one slipped arm touch must not refuse a map), and its U_total at most ``max_u_ratio`` times that of the
    same image without touches."""

    max_touch_residual: float = 0.25
    max_u_ratio: float = 1.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_touch_residual) and self.max_touch_residual > 0):
            raise ProbeMDEError(f"the map's max_touch_residual must be positive and finite, got "
                                f"{self.max_touch_residual}")
        if not (math.isfinite(self.max_u_ratio) and self.max_u_ratio > 0):
            raise ProbeMDEError(f"the map's max_u_ratio must be positive and finite, got {self.max_u_ratio}")


@dataclass(frozen=True)
class MapSanity:
    """One prediction's sanity figure. ``touch_residual_median`` / ``touch_residual_max``: the median and the
    largest |ln(predicted depth) - ln(touched depth)| over the touched pixels (unitless, 0 without touches);
    ``u_ratio``: its U_total over that of the same image without touches (1 without touches; > 1: the touches
    made the ensemble less sure)."""

    touch_residual_median: float = 0.0
    touch_residual_max: float = 0.0
    u_ratio: float = 1.0

    def problem(self, limits: MapSanityLimits) -> str | None:
        """Which limit the map fails, naming the figure and the limit, or None when it passes them."""
        if self.touch_residual_median > limits.max_touch_residual:
            return (f"its touch residual {self.touch_residual_median:.3g} (median |ln predicted - ln touched depth| "
                    f"over its touched pixels) exceeds max_touch_residual {limits.max_touch_residual:g}")
        if self.u_ratio > limits.max_u_ratio:
            return (f"its U ratio {self.u_ratio:.3g} (U_total over that without touches) exceeds max_u_ratio "
                    f"{limits.max_u_ratio:g}")
        return None


def touch_residuals(depth_m: np.ndarray, points_uvd: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """|ln(predicted depth) - ln(touched depth)| at each touched pixel of ``depth_m`` (H, W, m), for touches
    (u, v, depth_m) on an image of ``image_size`` (W, H): mapped to the map's grid and rounded as the ensemble
    maps them (probemde_core.model.sparse.sparse_map: the last touch of a pixel is the one it sees). A pixel whose
    prediction is not a positive depth counts as infinitely far off."""
    depth = np.asarray(depth_m, dtype=np.float64)
    pts = np.asarray(points_uvd, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0)
    h, w = depth.shape
    uv = rescale_uv(pts[:, :2], tuple(image_size), (w, h))
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & np.isfinite(pts[:, 2]) & (pts[:, 2] > 0)
    flat = (v * w + u)[inside]
    touched = pts[inside, 2]
    _, first_rev = np.unique(flat[::-1], return_index=True)
    keep = len(flat) - 1 - first_rev
    pred = depth.reshape(-1)[flat[keep]]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.abs(np.log(pred) - np.log(touched[keep]))
    return np.where(np.isfinite(pred) & (pred > 0), out, np.inf)


def u_ratio(u_total: float, reference_u_total: float) -> float:
    """U_total over the zero-touch ``reference_u_total`` of the same image (at most MAX_U_RATIO)."""
    if reference_u_total > 0:
        return float(min(u_total / reference_u_total, MAX_U_RATIO))
    return 1.0 if u_total <= 0 else MAX_U_RATIO


def map_sanity(prediction: Prediction, reference_u_total: float, points_uvd: np.ndarray | None = None,
               image_size: tuple[int, int] | None = None) -> MapSanity:
    """The sanity figure of ``prediction`` given its touches ``points_uvd`` (default: the prediction's own
    sparse_points) on an image of ``image_size`` (W, H; default: the prediction's rgb, else its own grid), and the
    U_total of the same image predicted without touches."""
    pts = prediction.sparse_points if points_uvd is None else points_uvd
    pts = np.zeros((0, 3)) if pts is None else np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return MapSanity()
    if image_size is None:
        src = prediction.rgb if prediction.rgb is not None else prediction.depth
        image_size = (int(np.shape(src)[1]), int(np.shape(src)[0]))
    depth = prediction.depth if prediction.network_depth is None else prediction.network_depth
    res = touch_residuals(depth, pts, image_size)
    res = np.minimum(res, MAX_TOUCH_RESIDUAL)
    median = float(np.median(res)) if len(res) else 0.0
    largest = float(res.max()) if len(res) else 0.0
    return MapSanity(touch_residual_median=median, touch_residual_max=largest,
                     u_ratio=u_ratio(prediction.u_total, reference_u_total))

