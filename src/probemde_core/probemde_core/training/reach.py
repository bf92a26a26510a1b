"""Where the arms reach in each training frame, so that a share of the sparse sets is drawn there (beyond the
paper: ``reach_probability`` in a profile's sparse_density, ``probemde train --reach-touches P``).

The arms' touches cluster near the walls, unlike the paper's random, cluster and pixel-likelihood sets, and the
arm-touch ensemble is overconfident after them (docs/MODEL_CARD.md). The masks are taken in the ground-truth depth
without the tube-body check (``reachability_mask(..., body=False)``): far cheaper than with it, and a superset of
the pixels reached with it, so no pixel an arm touches is left out.
Computed once per run and kept in its output directory (``reach_masks_<split>.npz``, reused while the frames and
arms are the same).
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Callable

import numpy as np

from ..arm.arm_config import ArmConfig
from ..arm.workspace import as_configs, reachability_mask
from ..camera import PinholeCamera
from ..data.dataset import SplitArrays
from ..io_utils import atomic_write

__all__ = ["reach_masks", "cached_reach_masks"]


def reach_masks(arrays: SplitArrays, arms: tuple[ArmConfig, ...] | None = None,
                progress: Callable | None = None) -> np.ndarray:
    """(N, H, W) bool: the pixels of each frame some arm reaches in its ground-truth depth (no body check)."""
    cfgs = as_configs(arms)
    n, h, w = arrays.depth.shape
    out = np.zeros((n, h, w), dtype=bool)
    bar = progress(total=n, desc="arm reach masks", unit="frame") if progress else None
    for i in range(n):
        camera = PinholeCamera(w, h, *(float(x) for x in arrays.intrinsics[i]))
        out[i] = reachability_mask(camera, arrays.depth[i], cfgs, body=False)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return out


def _key(arrays: SplitArrays, cfgs: tuple[ArmConfig, ...]) -> str:
    h = hashlib.sha256()
    for a in (arrays.depth, arrays.intrinsics):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr(cfgs).encode())
    return h.hexdigest()


def cached_reach_masks(arrays: SplitArrays, path: str | Path, arms: tuple[ArmConfig, ...] | None = None,
                       progress: Callable | None = None) -> np.ndarray:
    """``reach_masks``, read from ``path`` (.npz) when it was computed for the same frames and arms, else
    computed and written there."""
    cfgs, path = as_configs(arms), Path(path)
    key = _key(arrays, cfgs)
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) == key and z["masks"].shape == arrays.depth.shape:
                return z["masks"].astype(bool)
    masks = reach_masks(arrays, cfgs, progress)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, masks=masks, key=np.array(key))
    atomic_write(path, write)
    return masks
