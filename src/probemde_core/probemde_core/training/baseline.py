"""The RGB-only ("No Sparse Ground-Truth") baseline: its name, seed offset and always-empty sparse data."""
from __future__ import annotations

import numpy as np

from ..data.dataset import SplitArrays
from .batches import SparseBank, _Split, _to_split
from .profile import TrainSettings

RGB_ONLY = "rgb_only"
#: Seed offset of the RGB-only model (member k uses seed + k).
RGB_ONLY_SEED_OFFSET = 1000


def rgb_only_splits(train_arr: SplitArrays, val_arr: SplitArrays, settings: TrainSettings,
                    encoding: dict) -> tuple[_Split, _Split, np.ndarray]:
    """Train / val splits whose sparse sets are all empty (S = unobserved everywhere), plus the val sample ids."""
    empty = SparseBank(train_arr.depth, settings.sets_per_image, 0, settings.density, 0, empty_only=True)
    tr = _to_split(train_arr, empty, encoding)
    va = _to_split(val_arr, SparseBank(val_arr.depth, 1, 1, settings.density, 0, empty_only=True), encoding)
    return tr, va, np.arange(len(va.bank))
