"""Training data: loaded splits, fixed sparse sets with depth stretch and touch noise, and per-epoch batches."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from ..data.dataset import SplitArrays, load_split, read_manifest
from ..errors import DatasetError
from ..model.sparse import draw_training_indices, encode_depth
from .profile import TrainSettings


class SparseBank:
    """Fixed sparse sets of every image, stored as flat pixel indices (no per-set maps in memory)."""

    def __init__(self, depth: np.ndarray, n_sets: int, n_empty: int, density: dict, seed: int, empty_only: bool = False,
                 stretch: dict | None = None, touch_noise: dict | None = None, reach_masks: np.ndarray | None = None):
        """``reach_masks`` (N, H, W) bool: where the arms reach in each image, for density['reach_probability']
        (training.reach); None draws the paper's three strategies only."""
        self.n_sets = n_sets
        n = len(depth) * n_sets
        # depth stretch (the paper's remedy on real data): scale a sample's whole depth map - ground
        # truth and touches alike - by a random factor the image cannot reveal, so the model learns
        # to take absolute scale from S
        self.factors = np.ones(n, np.float32)
        if stretch and float(stretch.get("probability", 0)) > 0:
            g = np.random.default_rng([seed, 0x57E7C])
            lo, hi = (float(x) for x in stretch["range"])
            f = np.exp(g.uniform(np.log(lo), np.log(hi), n))
            self.factors = np.where(g.random(n) < float(stretch["probability"]), f, 1.0).astype(np.float32)
        chunks, lengths = [], []
        for i in range(len(depth)):
            rng = np.random.default_rng([seed, i])
            sets = ([np.zeros(0, np.int64)] * n_sets if empty_only
                    else draw_training_indices(depth[i], n_sets, rng, density, n_empty=n_empty,
                                               reach_mask=None if reach_masks is None else reach_masks[i]))
            chunks.extend(sets)
            lengths.extend(len(x) for x in sets)
        self.indices = torch.from_numpy(np.concatenate(chunks).astype(np.int64) if chunks else np.zeros(0, np.int64))
        self.offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self.noise_m = touch_noise_m(len(self.indices), touch_noise, np.random.default_rng([seed, 0x70C4]))
        # without a touch a stretch is only label noise: empty sets keep their true scale
        self.factors[np.asarray(lengths) == 0] = 1.0

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def maps(self, samples: np.ndarray, depth_rows: torch.Tensor, encoding: dict) -> torch.Tensor:
        """(B, H*W) sparse maps S for sample ids (image * n_sets + set) given their (B, H*W) depths; -1 elsewhere."""
        s = torch.full(depth_rows.shape, -1.0)
        for b, sid in enumerate(samples):
            idx = self.indices[self.offsets[sid]:self.offsets[sid + 1]]
            if len(idx):
                touched = depth_rows[b, idx] + self.noise_m[self.offsets[sid]:self.offsets[sid + 1]]
                s[b, idx] = encode_depth(touched.clamp(min=MIN_TOUCH_DEPTH_M), encoding)
        return s


#: A noisy touched depth is never written nearer than this (the encoding needs a positive depth).
MIN_TOUCH_DEPTH_M = 1e-4


def touch_noise_m(n: int, model: dict | None, rng: np.random.Generator) -> torch.Tensor:
    """(n,) float32 depth errors (m) of n touches under a touch-noise model (probemde calibrate's fit; zeros if none):
    bias + N(0, std^2), or with slip_probability a slip, bias + N(0, slip_std^2)."""
    if not model:
        return torch.zeros(n)
    slip = rng.random(n) < float(model.get("slip_probability", 0.0))
    spread = np.where(slip, float(model.get("slip_std_m", 0.0)), float(model["std_m"]))
    return torch.from_numpy((float(model["bias_m"]) + rng.normal(0.0, 1.0, n) * spread).astype(np.float32))


@dataclass
class _Split:
    rgb: torch.Tensor        # (N, 3, H, W) uint8
    depth: torch.Tensor      # (N, H*W) float32 (m), NaN invalid
    bank: SparseBank
    hw: tuple[int, int]
    encoding: dict

    def batch(self, samples: np.ndarray, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h, w = self.hw
        img = torch.from_numpy(samples // self.bank.n_sets)
        rgb = self.rgb[img].float().div_(255.0)
        depth = self.depth[img] * torch.from_numpy(self.bank.factors[samples])[:, None]
        s = self.bank.maps(samples, depth, self.encoding).view(-1, 1, h, w)
        return rgb.to(device), s.to(device), depth.view(-1, 1, h, w).to(device)

    def true_scale(self, samples: np.ndarray) -> np.ndarray:
        """1.0 for samples shown at their true depth scale, 0.0 for depth-stretched ones (float32)."""
        return (self.bank.factors[samples] == 1.0).astype(np.float32)


def _to_split(arrays: SplitArrays, bank: SparseBank, encoding: dict) -> _Split:
    n, h, w = arrays.depth.shape
    return _Split(torch.from_numpy(arrays.rgb).permute(0, 3, 1, 2).contiguous(),
                  torch.from_numpy(arrays.depth.reshape(n, h * w)), bank, (h, w), encoding)


def load_training_data(data_dir: str | os.PathLike, settings: TrainSettings) -> tuple[SplitArrays, SplitArrays, dict]:
    """Train and val splits at the settings' resolution, plus the manifest (DatasetError if unusable)."""
    manifest = read_manifest(data_dir)
    train = load_split(data_dir, "train", settings.resolution, limit=settings.max_frames)
    val = load_split(data_dir, "val", settings.resolution, limit=settings.max_frames)
    for name, split in (("train", train), ("val", val)):
        if not np.any(np.isfinite(split.depth) & (split.depth > 0)):
            raise DatasetError(f"dataset '{data_dir}' {name} split has no valid depth pixel")
    return train, val, manifest


def _split_stats(train: SplitArrays) -> tuple[list[float], list[float], float]:
    """RGB mean / std and median log depth (log m) of the training split, for the model's normalisation."""
    rgb = train.rgb.reshape(-1, 3).astype(np.float64) / 255.0
    valid = np.isfinite(train.depth) & (train.depth > 0)
    return rgb.mean(0).tolist(), np.maximum(rgb.std(0), 1e-3).tolist(), float(np.median(np.log(train.depth[valid])))


def _batches(order: np.ndarray, batch: int, world: int) -> list[np.ndarray]:
    """Global batches of an epoch; a final batch smaller than the number of ranks is dropped."""
    out = [order[i:i + batch] for i in range(0, len(order), batch)]
    return [b for b in out if len(b) >= world]
