"""Sparse ground-truth depth sets: the paper's three sampling strategies and the sparse-depth map S.

Strategies (paper, "Ensemble Training"), all drawing only pixels with valid depth and fully
determined by the ``numpy.random.Generator`` passed in:

* ``random``            -- k distinct valid pixels, uniformly;
* ``cluster``           -- a few Gaussian clusters around random valid centres;
* ``pixel_likelihood``  -- every valid pixel independently with a fixed probability.

Beyond the paper, with ``reach_probability`` > 0 in the density and a reach mask per image, that share of the
non-empty training sets is drawn instead among the pixels the arms reach (``reach_indices``), so the network also
learns from touch sets shaped like the arms' (clustered near the walls; training.reach). With
``dense_cluster_probability`` > 0, that share of the non-empty sets is instead a *dense cluster* set
(``dense_cluster_indices``): a few clusters of many touches within a few pixels, half of them with a few touches
spread over the image besides -- what a greedy planner, or a surgeon touching one region again and again, hands
the network; without such sets in training, dense clusters made the prediction run away (issue 37).

Points are (u, v, depth_m): pixel column, row (docs/ARCHITECTURE.md, "Conventions") and depth z in metres.

Depth encoding inside S
-----------------------
S is -1 where unobserved (the paper's sentinel) and, at touched pixels, by default
``ln(depth_m / 0.1 mm)`` (the ``log`` encoding; clamped at 0, i.e. depths under 0.1 mm read as
0.1 mm). Airway depths of 3-120 mm give 3.4-7.1. Why:

* log, because the network outputs log-depth: a touch then corrects the prediction additively
  (S - const - f is linear), and a global scale error is one offset. Measured on 600 training
  frames, 4-5 epochs (64x64): with the linear code (depth / 0.1 m) the network did not learn to use
  touches at all, with the log code it did (train loss 0.068 vs 0.089 under depth stretch);
* not log of metres: that is negative (ln 0.05 m = -3.0) and ln(0.368 m) = -1 exactly, so it would
  collide with the sentinel; the 0.1 mm reference keeps every real depth far above -1;
* not plain metres: 0.003-0.12 m sits 10-300x below |-1|, a faint signal next to the
  observed/unobserved contrast and the unit-scale RGB.

The ``linear`` encoding (``depth_m / 0.1 m``) stays available (``model.sparse_encoding`` in a
profile). Either code is an affine or monotone map applied before the network, so d u_total / d S
is taken w.r.t. this very map, at unobserved pixels too. The encoding is stored in every
checkpoint's config (``depth_encoding``), so a model always gets the code it was trained with.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..validation import MAX_MEASUREMENT_DEPTH_M

if TYPE_CHECKING:
    from ..camera import PinholeCamera

#: Metres per unit of S in the 'linear' encoding (S = depth_m / SPARSE_DEPTH_SCALE_M).
SPARSE_DEPTH_SCALE_M = 0.1
#: Reference depth of the 'log' encoding: S = ln(depth_m / 0.1 mm), clamped at 0 (never near -1).
LOG_DEPTH_REFERENCE_M = 1e-4
#: Value of S at unobserved pixels (paper: -1).
UNOBSERVED = -1.0
LINEAR_ENCODING = {"sparse": "linear", "scale_m": SPARSE_DEPTH_SCALE_M, "unobserved": UNOBSERVED,
                   "output": "log_metres"}
LOG_ENCODING = {"sparse": "log", "scale_m": LOG_DEPTH_REFERENCE_M, "unobserved": UNOBSERVED,
                "output": "log_metres"}
#: The default encoding (recorded in checkpoints as ``depth_encoding``).
DEPTH_ENCODING = LOG_ENCODING
STRATEGIES = ("random", "cluster", "pixel_likelihood")


def valid_pixels(depth_m: np.ndarray) -> np.ndarray:
    """Flat indices (row-major) of pixels whose depth is finite and positive."""
    d = np.asarray(depth_m)
    return np.flatnonzero(np.isfinite(d) & (d > 0))


def _points_from_flat(depth_m: np.ndarray, flat: np.ndarray) -> np.ndarray:
    h, w = depth_m.shape
    flat = np.asarray(flat, dtype=np.int64)
    v, u = np.divmod(flat, w)
    return np.stack([u, v, depth_m.reshape(-1)[flat]], axis=1).astype(np.float64).reshape(-1, 3)


def random_indices(depth_m: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Flat indices of ``k`` distinct valid pixels (all of them if fewer are valid)."""
    valid = valid_pixels(depth_m)
    k = int(min(max(k, 0), len(valid)))
    return np.sort(rng.choice(valid, size=k, replace=False)) if k else np.zeros(0, np.int64)


def cluster_indices(depth_m: np.ndarray, n_clusters: int, points_per_cluster: int, sigma_px: float,
                    rng: np.random.Generator) -> np.ndarray:
    """Flat indices of points in Gaussian clusters (std ``sigma_px``) around random valid centres.

    Offsets that land outside the image or on invalid depth are dropped; duplicates are merged.
    """
    h, w = depth_m.shape
    valid = valid_pixels(depth_m)
    if len(valid) == 0 or n_clusters <= 0 or points_per_cluster <= 0:
        return np.zeros(0, np.int64)
    centres = rng.choice(valid, size=min(n_clusters, len(valid)), replace=False)
    cv, cu = np.divmod(centres, w)
    offsets = rng.normal(0.0, sigma_px, size=(len(centres), points_per_cluster, 2))
    u = np.rint(cu[:, None] + offsets[..., 0]).astype(np.int64).ravel()
    v = np.rint(cv[:, None] + offsets[..., 1]).astype(np.int64).ravel()
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    flat = np.unique(v[inside] * w + u[inside])
    d = depth_m.reshape(-1)[flat]
    return flat[np.isfinite(d) & (d > 0)]


def disc_indices(depth_m: np.ndarray, centre_uv: tuple[int, int], n: int, radius_px: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Flat indices of min(``n``, available) distinct valid pixels within ``radius_px`` of ``centre_uv`` (u, v):
    a surgeon's touches of one small region."""
    h, w = depth_m.shape
    vv, uu = np.mgrid[0:h, 0:w]
    near = (np.hypot(uu - centre_uv[0], vv - centre_uv[1]) <= radius_px).reshape(-1)
    flat = valid_pixels(depth_m)
    flat = flat[near[flat]]
    return np.sort(rng.choice(flat, size=min(max(int(n), 0), len(flat)), replace=False))


#: dense-cluster ranges used when a profile's density names only ``dense_cluster_probability``
DENSE_CLUSTER_DEFAULTS = {"dense_cluster_count": [1, 2], "dense_cluster_points": [8, 80],
                          "dense_cluster_sigma_frac": [0.004, 0.025], "dense_spread_points": [1, 25]}


def dense_cluster_indices(depth_m: np.ndarray, density: dict, rng: np.random.Generator) -> np.ndarray:
    """Flat indices of one dense-cluster set: 1-2 Gaussian clusters of many points within a few pixels (ranges in
    ``density`` or DENSE_CLUSTER_DEFAULTS), and with probability 1/2 a few random valid pixels besides."""
    h, w = depth_m.shape
    d = {**DENSE_CLUSTER_DEFAULTS, **density}
    lo, hi = d["dense_cluster_count"]
    n_c = int(rng.integers(int(lo), int(hi) + 1))
    n_p = int(round(_log_uniform(rng, *d["dense_cluster_points"])))
    sigma = _log_uniform(rng, *d["dense_cluster_sigma_frac"]) * max(h, w)
    flat = cluster_indices(depth_m, n_c, n_p, sigma, rng)
    if rng.random() < 0.5:
        spread = random_indices(depth_m, int(round(_log_uniform(rng, *d["dense_spread_points"]))), rng)
        flat = np.union1d(flat, spread)
    return flat


def reach_indices(depth_m: np.ndarray, reach_mask: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Flat indices of ``k`` distinct valid pixels inside ``reach_mask`` (H, W) bool (all of them if fewer)."""
    valid = valid_pixels(depth_m)
    valid = valid[np.asarray(reach_mask, dtype=bool).reshape(-1)[valid]]
    k = int(min(max(k, 0), len(valid)))
    return np.sort(rng.choice(valid, size=k, replace=False)) if k else np.zeros(0, np.int64)


def pixel_likelihood_indices(depth_m: np.ndarray, probability: float, rng: np.random.Generator) -> np.ndarray:
    """Flat indices of valid pixels, each kept independently with ``probability``."""
    valid = valid_pixels(depth_m)
    return valid[rng.random(len(valid)) < probability]


def sample_points(depth_m: np.ndarray, strategy: str, rng: np.random.Generator, **density) -> np.ndarray:
    """(N, 3) points (u, v, depth_m) drawn from a ground-truth depth map with one strategy.

    ``density``: ``k`` for random; ``n_clusters, points_per_cluster, sigma_px`` for cluster;
    ``probability`` for pixel_likelihood.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    if strategy == "random":
        flat = random_indices(depth_m, int(density["k"]), rng)
    elif strategy == "cluster":
        flat = cluster_indices(depth_m, int(density["n_clusters"]), int(density["points_per_cluster"]),
                               float(density["sigma_px"]), rng)
    elif strategy == "pixel_likelihood":
        flat = pixel_likelihood_indices(depth_m, float(density["probability"]), rng)
    else:
        raise ValueError(f"unknown sparse sampling strategy '{strategy}' (expected one of {', '.join(STRATEGIES)})")
    return _points_from_flat(depth_m, flat)


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def draw_training_indices(depth_m: np.ndarray, n_sets: int, rng: np.random.Generator, density: dict,
                          n_empty: int = 1, reach_mask: np.ndarray | None = None) -> list[np.ndarray]:
    """``n_sets`` flat-index sets for one image: ``n_empty`` empty ones, then the three strategies in turn.

    Densities are log-uniform in the profile's ranges (``density``: random_points, cluster_count,
    cluster_points, cluster_sigma_frac, pixel_probability, each [lo, hi]), so training sees
    anything from a single touch to a few hundred points. With ``reach_mask`` (H, W) bool and
    ``density['reach_probability']`` p > 0, each non-empty set is with probability p instead
    ``reach_points`` (default: the random_points range) pixels inside the mask; the draws are those
    without a mask when p is 0, and an image whose mask holds no valid pixel keeps the three strategies. With
    ``density['dense_cluster_probability']`` q > 0, each other non-empty set is with probability q a dense-cluster
    set (``dense_cluster_indices``); with q = 0 the draws are those without it.
    """
    depth_m = np.asarray(depth_m, dtype=np.float32)
    h, w = depth_m.shape
    p_reach = float(density.get("reach_probability", 0.0))
    reachable = reach_mask is not None and p_reach > 0 and bool(
        np.any(np.asarray(reach_mask, dtype=bool) & np.isfinite(depth_m) & (depth_m > 0)))
    p_dense = float(density.get("dense_cluster_probability", 0.0))
    sets: list[np.ndarray] = []
    for j in range(n_sets):
        if j < n_empty:
            sets.append(np.zeros(0, np.int64))
            continue
        if reachable and rng.random() < p_reach:
            k = int(round(_log_uniform(rng, *density.get("reach_points", density["random_points"]))))
            sets.append(reach_indices(depth_m, reach_mask, k, rng))
            continue
        if p_dense > 0 and rng.random() < p_dense:
            sets.append(dense_cluster_indices(depth_m, density, rng))
            continue
        strategy = STRATEGIES[(j - n_empty) % len(STRATEGIES)]
        if strategy == "random":
            k = int(round(_log_uniform(rng, *density["random_points"])))
            sets.append(random_indices(depth_m, k, rng))
        elif strategy == "cluster":
            lo, hi = density["cluster_count"]
            n_c = int(rng.integers(int(lo), int(hi) + 1))
            n_p = int(round(_log_uniform(rng, *density["cluster_points"])))
            sigma = _log_uniform(rng, *density["cluster_sigma_frac"]) * max(h, w)
            sets.append(cluster_indices(depth_m, n_c, n_p, sigma, rng))
        else:
            sets.append(pixel_likelihood_indices(depth_m, _log_uniform(rng, *density["pixel_probability"]), rng))
    return sets


def depth_encoding(kind: str = "linear") -> dict:
    """The encoding record for ``kind``: 'linear' (depth_m / 0.1 m) or 'log' (ln(depth_m / 0.1 mm), >= 0)."""
    if kind == "linear":
        return dict(LINEAR_ENCODING)
    if kind == "log":
        return dict(LOG_ENCODING)
    raise ValueError(f"unknown sparse depth encoding '{kind}' (expected linear or log)")


def encode_depth(depth_m, encoding: dict | None = None):
    """Encoded S values of depths in metres (numpy or torch, elementwise), per ``encoding``."""
    enc = encoding or DEPTH_ENCODING
    scaled = depth_m / float(enc["scale_m"])
    if enc["sparse"] == "linear":
        return scaled
    if enc["sparse"] == "log":
        if hasattr(scaled, "clamp"):
            return scaled.clamp(min=1.0).log()
        return np.log(np.maximum(scaled, 1.0))
    raise ValueError(f"unknown sparse depth encoding '{enc['sparse']}'")


def decode_log_depth(s, encoding: dict | None = None):
    """ln depth_m (torch, elementwise) of encoded S values, per ``encoding`` (encode_depth's inverse; meaningless
    where S is unobserved)."""
    enc = encoding or DEPTH_ENCODING
    scale = math.log(float(enc["scale_m"]))
    if enc["sparse"] == "linear":
        return s.clamp(min=1e-6).log() + scale
    if enc["sparse"] == "log":
        return s + scale
    raise ValueError(f"unknown sparse depth encoding '{enc['sparse']}'")


def sparse_map(points_uvd: np.ndarray | Sequence, width: int, height: int,
               encoding: dict | None = None) -> np.ndarray:
    """The (H, W) float32 sparse-depth map S: encoded depth at touched pixels, -1 elsewhere.

    (u, v) are rounded to the nearest pixel; later points overwrite earlier ones at the same pixel.
    Raises ValueError for points outside the image or with non-finite / non-positive depth.
    """
    pts = np.asarray(points_uvd, dtype=np.float64).reshape(-1, 3) if len(points_uvd) else np.zeros((0, 3))
    s = np.full((height, width), UNOBSERVED, dtype=np.float32)
    if len(pts) == 0:
        return s
    if not np.all(np.isfinite(pts)):
        raise ValueError("sparse points must be finite (u, v, depth_m)")
    if np.any(pts[:, 2] <= 0):
        raise ValueError("sparse depths must be positive metres")
    u = np.rint(pts[:, 0]).astype(np.int64)
    v = np.rint(pts[:, 1]).astype(np.int64)
    outside = (u < 0) | (u >= width) | (v < 0) | (v >= height)
    if np.any(outside):
        i = int(np.flatnonzero(outside)[0])
        raise ValueError(f"sparse point ({pts[i, 0]:.2f}, {pts[i, 1]:.2f}) lies outside the {width}x{height} image")
    flat = v * width + u
    # keep the last point per pixel explicitly: first occurrence in the reversed list
    _, first_rev = np.unique(flat[::-1], return_index=True)
    keep = len(flat) - 1 - first_rev
    s.reshape(-1)[flat[keep]] = encode_depth(pts[keep, 2], encoding).astype(np.float32)
    return s


def contacts_on_grid(points_m: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(m, 3) (u, v, depth_m) on ``camera``'s grid of contact points (m, 3) in camera_optical, those inside the
    image and at most MAX_MEASUREMENT_DEPTH_M deep -- what the MDE server gives the ensemble."""
    uv, z = camera.project(np.asarray(points_m, dtype=np.float64).reshape(-1, 3))
    inside = camera.contains(uv) & (z <= MAX_MEASUREMENT_DEPTH_M)
    return np.column_stack([uv[inside], z[inside]])


def targets_as_sent(pixels_uv: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(n, 2) pixels of targets (n, 2) as an arm driver reads them from /probemde/probe_targets: their unit rays
    at the cloud's float32, projected onto ``camera``'s grid. The benchmark's simulated arm probes these, so that a
    benchmark row and the live session of its scene probe the same rays to the last bit."""
    rays = camera.rays(np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)).astype(np.float32)
    return camera.project(rays)[0]
