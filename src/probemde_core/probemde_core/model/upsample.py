"""Depth and variance from the ensemble's grid at the camera's resolution: RGB-guided, NaN-aware upsampling.

The ensemble predicts at its training resolution (64x64 for the shipped default); a stack reading
``/probemde/depth`` from a real endoscope wants depth on the camera's grid. ``guided_upsample`` is joint
bilateral upsampling (Kopf et al., SIGGRAPH 2007): each output pixel averages the 4x4 nearest grid
values, weighted by distance on the grid and by how alike the camera's colour at the pixel is to the
grid pixel's (area-averaged) colour, so depth edges follow image edges instead of the coarse grid.
Depth is averaged as log depth (a relative quantity, like the network's output); non-finite inputs get
no weight, and a pixel with no finite neighbour is NaN. ``bilinear_upsample`` is the plain baseline.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from ..errors import ProbeMDEError

#: Spatial spread of the joint bilateral weights, in grid (input) pixels.
SIGMA_GRID_PX = 0.6
#: Colour spread of the weights, in the [0, 1] RGB range (per-channel Euclidean distance).
SIGMA_COLOUR = 0.08

__all__ = ["SIGMA_GRID_PX", "SIGMA_COLOUR", "guided_upsample", "bilinear_upsample"]


def _grid_coords(n_out: int, n_in: int) -> np.ndarray:
    """Continuous input-grid coordinate of each output pixel centre (pixel centres aligned)."""
    return (np.arange(n_out) + 0.5) * n_in / n_out - 0.5


def _as_unit_rgb(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The guide image as float32 RGB in [0, 1] at ``size`` (W, H)."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ProbeMDEError(f"guide image must be (H, W, 3), got {img.shape}")
    img = img.astype(np.float32) / (255.0 if img.dtype == np.uint8 else 1.0)
    if (img.shape[1], img.shape[0]) != tuple(size):
        shrink = img.shape[1] > size[0] or img.shape[0] > size[1]
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return img


def guided_upsample(maps: dict[str, np.ndarray], rgb: np.ndarray, size: tuple[int, int],
                    sigma_grid_px: float = SIGMA_GRID_PX, sigma_colour: float = SIGMA_COLOUR) -> dict[str, np.ndarray]:
    """Each (h, w) map of ``maps`` at ``size`` (W, H), guided by the camera image ``rgb`` (any size, uint8 or [0, 1]).

    A map named 'depth' (metres, > 0) is averaged as log depth; the others (e.g. 'variance') as they are.
    All maps share the weights; a non-finite value of any map gives its grid pixel no weight in that map.
    """
    if not maps:
        return {}
    shapes = {np.shape(m) for m in maps.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ProbeMDEError(f"maps must be 2-D and of one shape, got {sorted(shapes)}")
    h, w = next(iter(shapes))
    out_w, out_h = (int(s) for s in size)
    guide_hi = torch.from_numpy(_as_unit_rgb(rgb, (out_w, out_h)))              # (H, W, 3)
    guide_lo = torch.from_numpy(_as_unit_rgb(rgb, (w, h)))                      # (h, w, 3)
    x = torch.from_numpy(_grid_coords(out_w, w)).float()
    y = torch.from_numpy(_grid_coords(out_h, h)).float()
    x0, y0 = torch.floor(x).long(), torch.floor(y).long()
    values = {}
    for name, m in maps.items():
        a = torch.as_tensor(np.asarray(m, dtype=np.float32))
        if name == "depth":
            a = torch.where(a > 0, torch.log(a.clamp_min(1e-12)), torch.full_like(a, float("nan")))
        values[name] = a
    acc = {name: torch.zeros(out_h, out_w, dtype=torch.float32) for name in maps}
    weight = {name: torch.zeros(out_h, out_w, dtype=torch.float32) for name in maps}
    for dy in (-1, 0, 1, 2):
        rows = (y0 + dy).clamp(0, h - 1)
        wy = torch.exp(-((y - (y0 + dy)) ** 2) / (2 * sigma_grid_px ** 2))
        for dx in (-1, 0, 1, 2):
            cols = (x0 + dx).clamp(0, w - 1)
            wx = torch.exp(-((x - (x0 + dx)) ** 2) / (2 * sigma_grid_px ** 2))
            colour = ((guide_hi - guide_lo[rows][:, cols]) ** 2).sum(-1)
            wgt = wy[:, None] * wx[None, :] * torch.exp(-colour / (2 * sigma_colour ** 2))
            wgt = wgt + 1e-6 * wy[:, None] * wx[None, :]       # an all-new colour still gets the spatial average
            for name, a in values.items():
                v = a[rows][:, cols]
                ok = torch.isfinite(v)
                acc[name] += torch.where(ok, wgt * v, 0.0)
                weight[name] += torch.where(ok, wgt, 0.0)
    out = {}
    for name in maps:
        r = torch.where(weight[name] > 0, acc[name] / weight[name].clamp_min(1e-30), float("nan"))
        out[name] = (torch.exp(r) if name == "depth" else r).numpy().astype(np.float32)
    return out


def bilinear_upsample(maps: dict[str, np.ndarray], size: tuple[int, int]) -> dict[str, np.ndarray]:
    """Each map at ``size`` (W, H) by plain bilinear interpolation (pixel centres aligned): the baseline."""
    return {name: cv2.resize(np.asarray(m, dtype=np.float32), tuple(int(s) for s in size),
                             interpolation=cv2.INTER_LINEAR) for name, m in maps.items()}
