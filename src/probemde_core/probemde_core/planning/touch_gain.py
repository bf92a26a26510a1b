"""A learned surrogate of look-ahead's score: how much one touch at a pixel would lower the relative variance.

Look-ahead asks the ensemble (one hallucinated forward pass per candidate and member); the surrogate reads the
answer off the prediction it already has: a quadratic ridge regression over per-pixel features of the relative
variance (at the pixel and smoothed at four scales), the log depth and its local relief, the distance to the nearest
touch and the position in the image. It is fitted to the ensemble's own hallucinated gains on training-split
scenes the ensemble never saw (``bench/lookahead_gain.py``) and stored beside the ensemble as plain JSON
(``lookahead_gain.json``). Its output ranks pixels within one image (the gain in units of that image's spread),
not across images.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt

from ..errors import ProbeMDEError
from ..io_utils import read_json, write_json

__all__ = ["FEATURES", "GAIN_FILE", "TouchGainModel", "gain_features", "relative_variance", "load_touch_gain"]

#: the file beside an ensemble's members that holds its surrogate
GAIN_FILE = "lookahead_gain.json"
FORMAT, VERSION = "probemde-touch-gain", 1
#: smoothing scales of the relative variance, as fractions of the image width (2, 4, 8, 16 px at 128)
BLUR_FRAC = (2 / 128, 4 / 128, 8 / 128, 16 / 128)
#: the relief scale of the log depth, as a fraction of the image width
RELIEF_FRAC = 8 / 128
#: the features, in order
FEATURES = ("log_vrel", *(f"log_vrel_blur{i}" for i in range(len(BLUR_FRAC))), "log_depth", "log_depth_relief",
            "log1p_touch_distance", "x", "y", "radius")


def relative_variance(variance: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """variance / depth² (look-ahead's relative objective), in float32."""
    depth = np.maximum(np.asarray(depth, dtype=np.float32), np.float32(1e-6))
    return (np.asarray(variance, dtype=np.float32) / depth ** 2).astype(np.float32)


def gain_features(vrel: np.ndarray, depth: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """(F, H, W) float32 features (FEATURES) of every pixel, from the relative variance, the depth in metres and
    the touched pixels; scales follow the image width, so a grid of another size sees the same neighbourhoods."""
    vrel = np.asarray(vrel, dtype=np.float32)
    h, w = vrel.shape
    feats = [np.log(np.maximum(vrel, 1e-12))]
    for frac in BLUR_FRAC:
        blurred = cv2.GaussianBlur(vrel, (0, 0), frac * w, borderType=cv2.BORDER_CONSTANT)
        feats.append(np.log(np.maximum(blurred, 1e-12)))
    log_depth = np.log(np.maximum(np.asarray(depth, dtype=np.float32), 1e-6))
    feats += [log_depth, log_depth - cv2.GaussianBlur(log_depth, (0, 0), RELIEF_FRAC * w)]
    measured = np.asarray(measured, dtype=bool)
    distance_px = distance_transform_edt(~measured) if measured.any() else np.full((h, w), float(np.hypot(h, w)))
    feats.append(np.log1p(distance_px * (128.0 / w)))          # in pixels of a 128-wide grid
    yy, xx = np.mgrid[0:h, 0:w]
    x, y = xx / max(w - 1, 1) - 0.5, yy / max(h - 1, 1) - 0.5
    feats += [x, y, np.hypot(x, y)]
    return np.stack([np.asarray(f, dtype=np.float32) for f in feats])


def _quadratic(z: np.ndarray) -> np.ndarray:
    """(..., F) standardised features -> (..., F + F(F+1)/2): themselves and their pairwise products."""
    i, j = np.triu_indices(z.shape[-1])
    return np.concatenate([z, z[..., i] * z[..., j]], axis=-1)


class TouchGainModel:
    """Quadratic ridge regression of a touch's gain, in units of its image's spread of gains (module docstring)."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, coef: np.ndarray, meta: dict | None = None):
        self.mean, self.std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
        self.coef = np.asarray(coef, np.float64)
        f = len(FEATURES)
        if self.mean.shape != (f,) or self.std.shape != (f,) or self.coef.shape != (f + f * (f + 1) // 2,):
            raise ProbeMDEError(f"a touch-gain model needs {f} features' mean and std and "
                                f"{f + f * (f + 1) // 2} coefficients")
        if not (np.isfinite(self.coef).all() and (self.std > 0).all()):
            raise ProbeMDEError("a touch-gain model has non-finite coefficients or a zero std")
        self.meta = dict(meta or {})

    @classmethod
    def fit(cls, features: np.ndarray, gains: np.ndarray, ridge: float = 1.0, meta: dict | None = None
            ) -> "TouchGainModel":
        """Fit to (S, C, F) features of C pixels in each of S images and their (S, C) exact gains."""
        x = np.asarray(features, np.float64)
        y = np.asarray(gains, np.float64)
        mean, std = x.reshape(-1, x.shape[-1]).mean(0), x.reshape(-1, x.shape[-1]).std(0) + 1e-9
        target = (y - y.mean(1, keepdims=True)) / (y.std(1, keepdims=True) + 1e-30)
        a = _quadratic((x - mean) / std).reshape(-1, len(mean) + len(mean) * (len(mean) + 1) // 2)
        coef = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ target.reshape(-1))
        return cls(mean, std, coef, meta)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Predicted gains of (..., F) features (larger: the touch lowers the relative variance more)."""
        return _quadratic((np.asarray(features, np.float64) - self.mean) / self.std) @ self.coef

    def gains(self, vrel: np.ndarray, depth: np.ndarray, measured: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(P,) predicted gain of a touch at each pixel (u, v) of ``pixels`` (P, 2), from the whole maps."""
        pixels = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
        feats = gain_features(vrel, depth, measured)
        return self.predict(feats[:, pixels[:, 1], pixels[:, 0]].T)

    def save(self, path: str | os.PathLike) -> Path:
        return write_json(path, {"format": FORMAT, "version": VERSION, "features": list(FEATURES),
                                 "mean": self.mean.tolist(), "std": self.std.tolist(), "coef": self.coef.tolist(),
                                 **({"meta": self.meta} if self.meta else {})})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TouchGainModel":
        doc: Any = read_json(path, "touch-gain model")
        if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
            raise ProbeMDEError(f"{path} is not a {FORMAT} file of version {VERSION}")
        if doc.get("features") != list(FEATURES):
            raise ProbeMDEError(f"{path} was fitted on other features ({doc.get('features')}) than this version's")
        try:
            return cls(doc["mean"], doc["std"], doc["coef"], doc.get("meta"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ProbeMDEError(f"{path}: a broken touch-gain model ({exc})") from None


def load_touch_gain(ensemble_dir: str | os.PathLike) -> TouchGainModel:
    """The surrogate fitted to the ensemble in ``ensemble_dir``; ProbeMDEError if it has none."""
    path = Path(ensemble_dir) / GAIN_FILE
    if not path.is_file():
        raise ProbeMDEError(f"the ensemble in {ensemble_dir} has no look-ahead surrogate ({GAIN_FILE}); fit one with "
                            f"`python -m bench.lookahead_gain fit` or use lookahead.scorer=ensemble")
    return TouchGainModel.load(path)
