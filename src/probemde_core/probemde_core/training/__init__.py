"""Training the MDE ensemble (paper, "Ensemble Training"): K members + the RGB-only baseline.

Every model sees the same data: each training image with ``sets_per_image`` fixed sparse sets
(one or more empty, the rest drawn with the three strategies of :mod:`probemde_core.model.sparse` at
log-uniform densities); an epoch visits every (image, set) pair once in a shuffled order. Members
differ only in their seed (initialisation and visiting order); the RGB-only model gets an empty S
always. Adam, the paper's scale-invariant loss, and for each model the weights of the epoch with the
lowest validation loss (fixed validation sparse sets) are kept.

Output directory::

    ensemble.json                      which files form the ensemble (+ validation metrics)
    member_<k>.safetensors / .json     kept weights + config of member k
    rgb_only.safetensors / .json       the "No Sparse Ground-Truth" model
    training_log.json                  per-epoch train / val loss of every model
    resume/<model>.json + .e<N>[.b<M>].safetensors   state after N epochs [and M batches of the next]
                                       (model, Adam, best weights)

After every epoch, and within one every ``save_every_s`` of training (single-process runs), the
state is written atomically (tensors first, then the JSON that points at them), so an interrupted
run resumes where that state was written with identical results.

Distributed: under ``torchrun`` (WORLD_SIZE > 1) each global batch is split across ranks and the
per-image losses are weighted so that DistributedDataParallel's gradient average equals the
single-process batch mean (gloo on CPU, NCCL on GPU); rank 0 writes all files.

Modules: :mod:`.profile` (settings), :mod:`.batches` (data, sparse sets, depth stretch),
:mod:`.loop` (one model's epochs), :mod:`.distributed`, :mod:`.resume` (per-epoch state),
:mod:`.baseline` (RGB-only model), :mod:`.report` (validation metrics), :mod:`.run` (orchestration).
"""
from __future__ import annotations

from importlib import import_module

from .profile import (PROFILES, TRAIN_SETS_SEED_OFFSET, VAL_SETS_SEED_OFFSET, TrainSettings, load_profile,
                      settings_from_profile)

#: the exports that need torch, imported on first use (the profiles and settings above do not)
_LAZY = {"RGB_ONLY": "baseline", "RGB_ONLY_SEED_OFFSET": "baseline", "rgb_only_splits": "baseline",
         "SparseBank": "batches", "_Split": "batches", "_to_split": "batches", "load_training_data": "batches",
         "Dist": "distributed", "init_distributed": "distributed", "train_model": "loop",
         "log_validation_metrics": "report", "validation_metrics": "report", "STATE_FORMAT": "resume",
         "train": "run", "train_on_engine": "run", "model_names": "run"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "PROFILES", "RGB_ONLY", "RGB_ONLY_SEED_OFFSET", "STATE_FORMAT", "TRAIN_SETS_SEED_OFFSET", "VAL_SETS_SEED_OFFSET",
    "Dist", "SparseBank", "TrainSettings", "init_distributed", "load_profile", "load_training_data",
    "log_validation_metrics", "model_names", "rgb_only_splits", "settings_from_profile", "train", "train_model",
    "train_on_engine", "validation_metrics",
]
