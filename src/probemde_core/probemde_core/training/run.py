"""Orchestration: train every member and the RGB-only model in order, then write the ensemble index and log."""
from __future__ import annotations

import os
import platform
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.distributed as dist

from ..model.checkpoint import load_checkpoint, read_ensemble_index, write_ensemble_index
from ..errors import ProbeMDEError
from ..data.dataset import SplitArrays, manifest_hash
from ..model.ensemble import resolve_ensemble_dir
from ..io_utils import ensure_writable_dir, write_json
from ..precision import resolve_precision
from ..model.sparse import depth_encoding
from ..model.unet import DepthUNet, count_parameters
from .baseline import RGB_ONLY, RGB_ONLY_SEED_OFFSET, rgb_only_splits
from .batches import SparseBank, _split_stats, _to_split, load_training_data
from .distributed import Dist, init_distributed
from .fit import train_model
from .profile import TRAIN_SETS_SEED_OFFSET, VAL_SETS_SEED_OFFSET, TrainSettings
from .report import CALIBRATION_TOUCHES, fit_calibration, log_validation_metrics, validation_metrics


def train(data_dir: str | os.PathLike, out_dir: str | os.PathLike, settings: TrainSettings,
          progress: Callable | None = None, log: Callable[[str], None] = print) -> dict:
    """Train (or resume) the ensemble members and the RGB-only model; write the ensemble directory."""
    d, device, created = init_distributed(settings.device)
    try:
        return _train(data_dir, out_dir, settings, d, device, progress, log)
    finally:
        if created:
            dist.destroy_process_group()


def _reach_masks(train_arr: SplitArrays, val_arr: SplitArrays, settings: TrainSettings, out: Path, d: Dist,
                 progress: Callable | None, say: Callable[[str], None]) -> tuple:
    """The arms' reach masks of the train and val frames when some sparse sets are drawn there (rank 0 computes
    and keeps them in the run's directory, the other ranks read them); (None, None) otherwise."""
    share = float(settings.density.get("reach_probability", 0.0))
    if share <= 0:
        return None, None
    from .reach import cached_reach_masks        # the arm model: only for runs that draw sets where it reaches
    paths = (out / "reach_masks_train.npz", out / "reach_masks_val.npz")
    if d.is_main:
        masks = tuple(cached_reach_masks(a, p, progress=progress) for a, p in zip((train_arr, val_arr), paths))
        say(f"{100 * share:.0f} % of the sparse sets drawn where the arms reach "
            f"({100 * masks[0].mean():.0f} % of the training pixels)")
    d.barrier()
    return masks if d.is_main else tuple(cached_reach_masks(a, p) for a, p in zip((train_arr, val_arr), paths))


def _copy_rgb_only(source: Path, out: Path, d: Dist) -> str:
    """Copy the RGB-only model of the ensemble whose members get variance heads (rank 0); returns its stem."""
    index = read_ensemble_index(source)
    if not index.get("rgb_only"):
        raise ProbeMDEError(f"--heads-on: '{source}' has no RGB-only model to copy "
                            "(pass --no-rgb-only to train the heads without one)")
    if d.is_main:
        load_checkpoint(source / index["rgb_only"])                       # checked before it is copied
        for ext in (".json", ".safetensors"):
            shutil.copyfile(source / (index["rgb_only"] + ext), out / (index["rgb_only"] + ext))
    d.barrier()
    return str(index["rgb_only"])


def _train(data_dir, out_dir, settings: TrainSettings, d: Dist, device: torch.device, progress, log) -> dict:
    _check_only(settings)
    if settings.threads:
        torch.set_num_threads(settings.threads)
    say = log if d.is_main else (lambda _msg: None)
    out = Path(out_dir)
    if d.is_main:
        ensure_writable_dir(out / "resume")
    d.barrier()
    train_arr, val_arr, manifest = load_training_data(data_dir, settings)
    stats = _split_stats(train_arr)
    say(f"data: {len(train_arr)} train / {len(val_arr)} val frames "
        f"at {settings.resolution[0]}x{settings.resolution[1]}, "
        f"{settings.sets_per_image} sparse sets per image; device {device}, {d.world} process(es)")
    reach = _reach_masks(train_arr, val_arr, settings, out, d, progress, say)
    train_sets = SparseBank(train_arr.depth, settings.sets_per_image, settings.empty_sets, settings.density,
                            settings.seed + TRAIN_SETS_SEED_OFFSET, stretch=settings.stretch,
                            touch_noise=settings.touch_noise, reach_masks=reach[0])
    # validation touches are noisy (and where the arms reach) like the training ones: the kept epoch is the best
    # for the touches it will get
    val_sets = SparseBank(val_arr.depth, settings.val_sets_per_image, settings.empty_sets, settings.density,
                          settings.seed + VAL_SETS_SEED_OFFSET, touch_noise=settings.touch_noise,
                          reach_masks=reach[1])
    val_ids = np.arange(len(val_sets))
    enc = depth_encoding(settings.sparse_encoding)
    train_split, val_split = _to_split(train_arr, train_sets, enc), _to_split(val_arr, val_sets, enc)
    base_info = {"profile": settings.profile, "resolution": list(settings.resolution), "depth_encoding": enc,
                 "data_manifest_hash": manifest_hash(manifest), "data_dir": str(data_dir),
                 "train_frames": len(train_arr), "val_frames": len(val_arr), "settings": settings.run_key(),
                 "precision_used": resolve_precision(settings.precision, device)}   # what 'auto' meant on this machine
    models = [(f"member_{k}", settings.seed + k) for k in range(settings.members)]
    rgb_only = RGB_ONLY if settings.rgb_only else None
    if settings.rgb_only and settings.heads_on:
        # heads go on members only: the source's RGB-only model is kept as it is
        rgb_only = _copy_rgb_only(resolve_ensemble_dir(settings.heads_on), out, d)
    elif settings.rgb_only:
        models.append((RGB_ONLY, settings.seed + RGB_ONLY_SEED_OFFSET))

    def fit(selected: list[tuple[str, int]]) -> list[dict]:
        """Train (or resume) each (name, seed) in order; their summaries."""
        done = []
        for name, seed in selected:
            if name == RGB_ONLY:
                tr, va, ids = rgb_only_splits(train_arr, val_arr, settings, enc)
            else:
                tr, va, ids = train_split, val_split, val_ids
            done.append(train_model(name, seed, tr, va, ids, settings, stats, out, d, device, progress, say, base_info))
        return done

    if settings.only is not None and set(settings.only) != {name for name, _ in models}:
        # some of the models only (--models): no index, calibration or validation until all are trained
        summaries = fit([(name, seed) for name, seed in models if name in settings.only])
        say(f"trained {', '.join(settings.only)} only: run the same command without --models once the other "
            "models are trained too, to write the ensemble (finished models are not trained again)")
        return {"profile": settings.profile, "resolution": list(settings.resolution), "models": summaries,
                "partial": True, "data_manifest_hash": base_info["data_manifest_hash"],
                "train_seconds": float(sum(s["train_seconds"] for s in summaries)), "world_size": d.world}
    summaries = fit(models)
    result = {"profile": settings.profile, "resolution": list(settings.resolution), "parameters_per_model":
              count_parameters(DepthUNet(settings.widths, settings.sparse_channels,
                                         **settings.unet_options(settings.heteroscedastic))),
              "data_manifest_hash": base_info["data_manifest_hash"], "models": summaries,
              "train_seconds": float(sum(s["train_seconds"] for s in summaries)), "world_size": d.world}
    if d.is_main:
        members = [s["model"] for s in summaries if s["model"] != RGB_ONLY]
        info = {"profile": settings.profile, "resolution": list(settings.resolution),
                "data_manifest_hash": base_info["data_manifest_hash"],
                "seeds": {s["model"]: s["seed"] for s in summaries},
                "val_loss": {s["model"]: s["best_val_loss"] for s in summaries}}
        write_ensemble_index(out, members, rgb_only, info)
        if settings.heads_on:
            info["heads_on"] = str(settings.heads_on)
        if settings.init_from:
            info["init_from"] = str(settings.init_from)
        if settings.calibrate:
            info["variance_scale"] = fit_calibration(out, data_dir, limit=settings.max_frames,
                                                     touch_noise=settings.touch_noise)
            info["variance_scale_fitted_on"] = ("val split, random touches " + ", ".join(map(str, CALIBRATION_TOUCHES))
                                                + (", with the training touch noise" if settings.touch_noise else
                                                   ", exact ground-truth depths"))
            table = info["variance_scale"]
            log("variance scale fitted on the val split, per touch count: " + ", ".join(
                f"{int(n)}: x{v:.3f}" for n, v in zip(table["touches"], table["scale"])))
            write_ensemble_index(out, members, rgb_only, info)
        metrics = validation_metrics(out, data_dir, touches=(0, 25), limit=settings.max_frames)
        result["val_metrics"] = metrics
        log_validation_metrics(metrics, log)
        write_ensemble_index(out, members, rgb_only, {**info, "val_metrics": metrics})
        write_json(out / "training_log.json", result)
    d.barrier()
    return result


def model_names(settings: TrainSettings) -> list[str]:
    """The models this run trains: its members, and the RGB-only model unless it is copied (--heads-on) or off."""
    trains_rgb_only = settings.rgb_only and not settings.heads_on          # --heads-on copies it instead
    return [f"member_{k}" for k in range(settings.members)] + ([RGB_ONLY] if trains_rgb_only else [])


def train_on_engine(data_dir: str | os.PathLike, out_dir: str | os.PathLike, settings: TrainSettings,
                    engine: str = "ray", workers: int | None = None, address: str | None = None,
                    progress: Callable | None = None, log: Callable[[str], None] = print) -> dict:
    """Train the run's models (or ``settings.only``) as independent tasks on ``engine``, each in its own process
    with ``settings.threads`` (default 1) torch threads and, for a CUDA device, a GPU of its own, then join them
    here as ``train`` does; the same weights
    as one run of ``train``. Every worker must see ``out_dir`` and ``data_dir`` (one machine, or a shared
    filesystem): each task writes its model's weights and resumable state there."""
    from ..engine import map_tasks

    _check_only(settings)
    threads = int(settings.threads or 1)
    settings = replace(settings, threads=threads)
    names = list(settings.only or model_names(settings))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def one(name: str) -> str:
        if not out.is_dir():
            raise ProbeMDEError(f"{out} is not visible on this worker ({platform.node()}): training on a cluster "
                                "needs --out and --data on a filesystem every node shares")
        train(data_dir, out, replace(settings, only=(name,)), progress=None, log=lambda _line: None)
        return name

    on_gpu = str(settings.device).startswith("cuda") or (settings.device == "auto" and torch.cuda.is_available())
    map_tasks(one, names, engine=engine, workers=workers, address=address, threads_per_task=threads,
              gpus_per_task=1.0 if on_gpu else 0.0,
              progress=None if progress is None else (lambda it: progress(it, total=len(names), desc="models",
                                                                          unit="model")),
              on_result=lambda name, _: log(f"{name}: trained"))
    return train(data_dir, out, settings, progress=progress, log=log)


def _check_only(settings: TrainSettings) -> None:
    """ProbeMDEError when --models names a model this run does not have."""
    if settings.only is None:
        return
    names = model_names(settings)
    unknown = sorted(set(settings.only) - set(names))
    if unknown:
        raise ProbeMDEError(f"--models: {', '.join(unknown)} not among this run's models ({', '.join(names)})")
