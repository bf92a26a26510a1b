"""The ensemble's answer for one image and one sparse set, as the planners and nodes consume it."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Prediction:
    """Dense outputs at the ensemble's resolution (H, W).

    depth     -- ensemble mean depth, metres
    variance  -- pixelwise variance U, metres^2: the population variance over members (the paper's U), plus the
                 members' mean predicted (aleatoric) variance for a heteroscedastic ensemble, times its variance_scale
    u_total   -- mean of U over all pixels (the paper's U_total), metres^2
    gradient  -- dU_total / dS, the gradient of u_total w.r.t. the sparse-depth input map
    members   -- (K, H, W) per-member depths, metres (optional: diagnostics, the lookahead planner)
    rgb       -- the (H_i, W_i, 3) image the ensemble was given (optional: planners that predict again, lookahead)
    sparse_points -- the (N, 3) (u, v, depth_m) points it was given, on the grid of ``rgb`` (optional, as rgb)
    epistemic_variance -- (H, W) the members' spread part of U, metres^2 (optional; U itself for the paper's ensemble)
    aleatoric_variance -- (H, W) the members' predicted-variance part of U, metres^2 (optional; zero without heads)
    network_depth -- (H, W) the members' mean depth before the touch correction, metres (optional: only an ensemble
                 with one gives it; the map's sanity figure asks how far the networks themselves miss the touches)
    """

    depth: np.ndarray
    variance: np.ndarray
    u_total: float
    gradient: np.ndarray
    members: np.ndarray | None = None
    rgb: np.ndarray | None = None
    sparse_points: np.ndarray | None = None
    epistemic_variance: np.ndarray | None = None
    aleatoric_variance: np.ndarray | None = None
    network_depth: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.depth.shape)  # type: ignore[return-value]

    @classmethod
    def from_server(cls, depth: np.ndarray, variance: np.ndarray, u_total: float, gradient: np.ndarray,
                    rgb: np.ndarray | None = None) -> "Prediction":
        """The MDE server's published images as a Prediction on the planner's grid, the gradient's: depth and
        variance that the server upsampled (its ``output_resolution``) are area-averaged back onto it."""
        grid = np.shape(gradient)
        return cls(depth=_area_resample(depth, grid), variance=_area_resample(variance, grid), u_total=u_total,
                   gradient=gradient, rgb=rgb)


def _area_resample(image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """A (H, W) map on an (h, w) grid by area averaging (as it is when the shapes agree)."""
    image = np.asarray(image)
    if image.shape == tuple(shape):
        return image
    import cv2   # only when the server publishes at another size

    return cv2.resize(image.astype(np.float32), (int(shape[1]), int(shape[0])), interpolation=cv2.INTER_AREA)
