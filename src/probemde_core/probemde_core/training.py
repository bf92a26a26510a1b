"""Training the MDE ensemble (paper, "Ensemble Training"): K members + the RGB-only baseline.

Every model sees the same data: each training image with ``sets_per_image`` fixed sparse sets
(one or more empty, the rest drawn with the three strategies of :mod:`probemde_core.sparse` at
log-uniform densities); an epoch visits every (image, set) pair once in a shuffled order. Members
differ only in their seed (initialisation and visiting order); the RGB-only model gets an empty S
always. Adam, the paper's scale-invariant loss, and for each model the weights of the epoch with the
lowest validation loss (fixed validation sparse sets) are kept.

Output directory::

    ensemble.json                      which files form the ensemble (+ validation metrics)
    member_<k>.safetensors / .json     kept weights + config of member k
    rgb_only.safetensors / .json       the "No Sparse Ground-Truth" model
    training_log.json                  per-epoch train / val loss of every model
    resume/<model>.json + .e<N>.safetensors   per-epoch state (model, Adam, best weights)

After every epoch the state is written atomically (tensors first, then the JSON that points at
them), so an interrupted run resumes from its last finished epoch with identical results.

Distributed: under ``torchrun`` (WORLD_SIZE > 1) each global batch is split across ranks and the
per-image losses are weighted so that DistributedDataParallel's gradient average equals the
single-process batch mean (gloo on CPU, NCCL on GPU); rank 0 writes all files.
"""
from __future__ import annotations

import math
import os
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.distributed as dist

from .checkpoint import (file_sha256, load_tensors, save_checkpoint, save_tensors, write_ensemble_index)
from .config import load_yaml
from .dataset import SplitArrays, load_split, manifest_hash, read_manifest
from .errors import CheckpointError, DatasetError, ProbeMDEError
from .io_utils import ensure_writable_dir, read_json, write_json
from .losses import scale_invariant_loss_per_image
from .sparse import depth_encoding, draw_training_indices, encode_depth, random_indices
from .unet import DepthUNet, count_parameters

PROFILES = ("cpu", "paper")
RGB_ONLY = "rgb_only"
STATE_FORMAT = "probemde-train-state"
#: Seed offsets: member k uses seed + k; the RGB-only model seed + 1000; sparse sets seed + 2000/3000.
RGB_ONLY_SEED_OFFSET, TRAIN_SETS_SEED_OFFSET, VAL_SETS_SEED_OFFSET = 1000, 2000, 3000


@dataclass
class TrainSettings:
    """Everything that defines a training run (a profile plus command-line overrides)."""

    profile: str
    resolution: tuple[int, int]
    widths: list[int]
    sparse_channels: int = 16
    convs_per_stage: int = 1
    epochs: int = 50
    batch_size: int = 8
    lr: float = 3e-4
    members: int = 3
    rgb_only: bool = True
    sets_per_image: int = 10
    empty_sets: int = 1
    val_sets_per_image: int = 4
    density: dict = field(default_factory=dict)
    stretch: dict = field(default_factory=dict)      # depth stretch augmentation: probability, range
    precision: str = "fp32"           # training autocast: fp32 or bf16
    sparse_encoding: str = "linear"   # how depths are written into S (see probemde_core.sparse)
    seed: int = 0
    max_frames: int | None = None
    device: str = "auto"
    threads: int | None = None

    def run_key(self) -> dict:
        """What must match to resume a model's state (epochs, device and member count may change)."""
        d = asdict(self)
        for k in ("epochs", "device", "members", "rgb_only", "threads"):
            d.pop(k)
        d["resolution"] = list(self.resolution)
        return d


def load_profile(name: str) -> dict:
    """config/profiles/<name>.yaml as a dict; ProbeMDEError for an unknown profile."""
    if name not in PROFILES:
        raise ProbeMDEError(f"unknown profile '{name}' (expected one of {', '.join(PROFILES)})")
    return load_yaml(f"profiles/{name}.yaml")


def settings_from_profile(name: str, **overrides: Any) -> TrainSettings:
    """TrainSettings of a profile, with every non-None override applied."""
    p = load_profile(name)
    t = p["training"]
    res = p["resolution"]
    s = TrainSettings(
        profile=name, resolution=(int(res[0]), int(res[1])), widths=[int(w) for w in p["model"]["widths"]],
        sparse_channels=int(p["model"].get("sparse_channels", 16)),
        convs_per_stage=int(p["model"].get("convs_per_stage", 1)), epochs=int(t["epochs"]),
        batch_size=int(t["batch_size"]), lr=float(t["lr"]), members=int(t["members"]),
        sets_per_image=int(t["sparse_sets_per_image"]), empty_sets=int(t.get("empty_sets", 1)),
        val_sets_per_image=int(t.get("val_sparse_sets_per_image", 4)), density=dict(t["sparse_density"]),
        stretch=dict(t.get("depth_stretch", {}) or {}),
        precision=str(t.get("precision", "fp32")), seed=int(t.get("seed", 0)),
        sparse_encoding=str(p["model"].get("sparse_encoding", "linear")))
    s = replace(s, **{k: v for k, v in overrides.items() if v is not None})
    if s.resolution[0] % 8 or s.resolution[1] % 8:
        raise ProbeMDEError(f"resolution {s.resolution[0]}x{s.resolution[1]} must be a multiple of 8 (3 poolings)")
    if s.sparse_encoding not in ("linear", "log"):
        raise ProbeMDEError(f"sparse depth encoding must be linear or log, got '{s.sparse_encoding}'")
    if s.precision not in ("fp32", "bf16"):
        raise ProbeMDEError(f"training precision must be fp32 or bf16, got '{s.precision}'")
    return s


# ----------------------------------------------------------------------------------------- data

class SparseBank:
    """Fixed sparse sets of every image, stored as flat pixel indices (no per-set maps in memory)."""

    def __init__(self, depth: np.ndarray, n_sets: int, n_empty: int, density: dict, seed: int, empty_only: bool = False,
                 stretch: dict | None = None):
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
                    else draw_training_indices(depth[i], n_sets, rng, density, n_empty=n_empty))
            chunks.extend(sets)
            lengths.extend(len(x) for x in sets)
        self.indices = torch.from_numpy(np.concatenate(chunks).astype(np.int64) if chunks else np.zeros(0, np.int64))
        self.offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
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
                s[b, idx] = encode_depth(depth_rows[b, idx], encoding)
        return s


@dataclass
class _Split:
    rgb: torch.Tensor        # (N, 3, H, W) uint8
    depth: torch.Tensor      # (N, H*W) float32, NaN invalid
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


# ----------------------------------------------------------------------------------- distributed

@dataclass
class Dist:
    """This process's place in a (possibly single-process) distributed run."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def active(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def all_sum(self, values: list[float]) -> list[float]:
        if not self.active:
            return values
        t = torch.tensor(values, dtype=torch.float64)
        dist.all_reduce(t)
        return t.tolist()

    def barrier(self) -> None:
        if self.active:
            dist.barrier()


def init_distributed(device: str) -> tuple[Dist, torch.device, bool]:
    """Read WORLD_SIZE / RANK / LOCAL_RANK (torchrun), start the process group, pick the device.

    Returns the rank info, the device and whether this call created the process group.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ProbeMDEError("--device cuda was asked for but no CUDA GPU is available")
        dev = torch.device("cuda", local) if device == "cuda" else torch.device(device)
        torch.cuda.set_device(dev)
    elif device == "cpu":
        dev = torch.device("cpu")
    else:
        raise ProbeMDEError(f"unknown device '{device}' (expected auto, cpu, cuda or cuda:N)")
    created = False
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo", rank=rank, world_size=world)
        created = True
    return Dist(rank, world, local), dev, created


# ---------------------------------------------------------------------------------- model state

def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors = {f"opt.{i}.{k}": (v if torch.is_tensor(v) else torch.tensor(v))
               for i, st in sd["state"].items() for k, v in st.items()}
    return tensors, {"param_groups": sd["param_groups"], "state_keys": {str(i): list(st) for i, st in sd["state"].items()}}


def _load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state = {int(i): {k: tensors[f"opt.{i}.{k}"] for k in keys} for i, keys in meta["state_keys"].items()}
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def _state_paths(out: Path, name: str) -> Path:
    return out / "resume" / f"{name}.json"


def _save_state(out: Path, name: str, epoch: int, model: DepthUNet, opt: torch.optim.Optimizer,
                best: dict[str, torch.Tensor], info: dict) -> None:
    """Atomically record the state after ``epoch`` finished epochs: tensors first, then the JSON."""
    opt_t, opt_meta = _optimizer_tensors(opt)
    tensors = {**{f"model.{k}": v for k, v in model.state_dict().items()},
               **{f"best.{k}": v for k, v in best.items()}, **opt_t}
    weights = out / "resume" / f"{name}.e{epoch}.safetensors"
    save_tensors(weights, tensors)
    js = _state_paths(out, name)
    old = read_json(js).get("tensors") if js.is_file() else None
    write_json(js, {"format": STATE_FORMAT, "model": name, "epoch": epoch, "tensors": weights.name,
                    "tensors_sha256": file_sha256(weights), "optimizer": opt_meta, **info})
    if old and old != weights.name:
        (out / "resume" / old).unlink(missing_ok=True)


def _load_state(out: Path, name: str, run_key: dict) -> dict | None:
    js = _state_paths(out, name)
    if not js.is_file():
        return None
    try:
        st = read_json(js, "training state")
    except ProbeMDEError as exc:
        raise CheckpointError(f"{exc}; delete '{js}' to restart this model") from None
    if st.get("format") != STATE_FORMAT:
        raise CheckpointError(f"'{js}' is not a ProbeMDE training state; delete it to restart")
    if st.get("run_key") != run_key:
        diff = sorted(k for k in set(run_key) | set(st.get("run_key", {}))
                      if run_key.get(k) != st.get("run_key", {}).get(k))
        raise CheckpointError(f"'{out}' holds a run with other settings ({', '.join(diff)} differ); "
                              "use a new --out directory or the same settings")
    tpath = out / "resume" / st["tensors"]
    if not tpath.is_file() or file_sha256(tpath) != st["tensors_sha256"]:
        raise CheckpointError(f"training state '{tpath}' is missing or corrupt; delete '{js}' to restart this model")
    st["_tensors"] = load_tensors(tpath)
    return st


# ------------------------------------------------------------------------------------ training

def _split_stats(train: SplitArrays) -> tuple[list[float], list[float], float]:
    rgb = train.rgb.reshape(-1, 3).astype(np.float64) / 255.0
    valid = np.isfinite(train.depth) & (train.depth > 0)
    return rgb.mean(0).tolist(), np.maximum(rgb.std(0), 1e-3).tolist(), float(np.median(np.log(train.depth[valid])))


def _evaluate(model: torch.nn.Module, split: _Split, ids: np.ndarray, batch: int, d: Dist, device: torch.device) -> float:
    """Mean per-sample scale-invariant loss over ``ids`` (shared across ranks), fp32."""
    model.eval()
    total, count = 0.0, 0.0
    mine = ids[d.rank::d.world]
    with torch.no_grad():
        for i in range(0, len(mine), batch):
            rgb, s, gt = split.batch(mine[i:i + batch], device)
            per = scale_invariant_loss_per_image(model(rgb, s), gt)
            total += float(per.sum())
            count += len(per)
    total, count = d.all_sum([total, count])
    model.train()
    return total / max(count, 1.0)


def _batches(order: np.ndarray, batch: int, world: int) -> list[np.ndarray]:
    """Global batches of an epoch; a final batch smaller than the number of ranks is dropped."""
    out = [order[i:i + batch] for i in range(0, len(order), batch)]
    return [b for b in out if len(b) >= world]


def train_model(name: str, seed: int, train: _Split, val: _Split, val_ids: np.ndarray, settings: TrainSettings,
                stats: tuple, out: Path, d: Dist, device: torch.device, progress: Callable | None,
                log: Callable[[str], None], base_info: dict) -> dict:
    """Train one model (or resume it) and write its kept weights; returns its summary."""
    run_key = {**settings.run_key(), "model": name, "model_seed": seed}
    state = _load_state(out, name, run_key)
    torch.manual_seed(seed)
    model = DepthUNet(settings.widths, settings.sparse_channels, init_log_depth=stats[2],
                      convs_per_stage=settings.convs_per_stage)
    with torch.no_grad():
        model.rgb_mean.copy_(torch.tensor(stats[0]).view(1, 3, 1, 1))
        model.rgb_std.copy_(torch.tensor(stats[1]).view(1, 3, 1, 1))
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    history: list[dict] = []
    start, best_val, best_epoch = 0, math.inf, -1
    best = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if state is not None:
        t = state["_tensors"]
        model.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("model.")})
        best = {k[5:]: v for k, v in t.items() if k.startswith("best.")}
        _load_optimizer(opt, t, state["optimizer"])
        start, best_val, best_epoch = int(state["epoch"]), float(state["best_val_loss"]), int(state["best_epoch"])
        history = list(state["history"])
        if start < settings.epochs:
            log(f"{name}: resuming after epoch {start} (best val {best_val:.5f} at epoch {best_epoch})")
    net = model
    if d.active:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    autocast = (torch.autocast(device_type=device.type, dtype=torch.bfloat16) if settings.precision == "bf16"
                else nullcontext())
    n_samples = len(train.bank)
    for epoch in range(start, settings.epochs):
        t0 = time.perf_counter()
        order = np.random.default_rng([seed, epoch]).permutation(n_samples)
        batches = _batches(order, settings.batch_size, d.world)
        bar = progress(total=len(batches), desc=f"{name} epoch {epoch + 1}/{settings.epochs}", unit="batch") \
            if (progress and d.is_main) else None
        total, count = 0.0, 0
        net.train()
        for gb in batches:
            mine = gb[d.rank::d.world]
            rgb, s, gt = train.batch(mine, device)
            with autocast:
                out_log = net(rgb, s)
            per = scale_invariant_loss_per_image(out_log, gt)
            # DDP averages gradients over ranks: weight so the result is the global batch mean
            loss = per.sum() * (d.world / len(gb))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(per.detach().sum())
            count += len(per)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{total / count:.4f}")
        if bar is not None:
            bar.close()
        total, count = d.all_sum([total, float(count)])
        train_loss = total / max(count, 1.0)
        val_loss = _evaluate(model, val, val_ids, max(settings.batch_size, 8), d, device)
        if not math.isfinite(train_loss):
            raise ProbeMDEError(f"{name}: training diverged (loss {train_loss}) in epoch {epoch + 1}")
        improved = val_loss < best_val
        if improved:
            best_val, best_epoch = val_loss, epoch + 1
            best = {k: v.detach().clone() for k, v in model.state_dict().items()}
        secs = time.perf_counter() - t0
        history.append({"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss, "seconds": secs,
                        "samples": int(count)})
        log(f"{name} epoch {epoch + 1}/{settings.epochs}: train {train_loss:.5f}  val {val_loss:.5f}"
            f"{'  (best)' if improved else ''}  {secs:.0f} s  {count / secs:.1f} samples/s")
        if d.is_main:
            _save_state(out, name, epoch + 1, model, opt, best,
                        {"run_key": run_key, "best_val_loss": best_val, "best_epoch": best_epoch, "history": history})
        d.barrier()
    summary = {"model": name, "seed": seed, "best_val_loss": best_val, "best_epoch": best_epoch,
               "epochs": len(history), "history": history,
               "train_seconds": float(sum(h["seconds"] for h in history))}
    if d.is_main:
        final = DepthUNet(settings.widths, settings.sparse_channels, convs_per_stage=settings.convs_per_stage)
        final.load_state_dict({k: v.cpu() for k, v in best.items()})
        save_checkpoint(out / name, final, {**base_info, "model": name, "kind": "rgb_only" if name == RGB_ONLY else "member",
                                            "seed": seed, "val_loss": best_val, "epoch": best_epoch})
    d.barrier()
    return summary


def train(data_dir: str | os.PathLike, out_dir: str | os.PathLike, settings: TrainSettings,
          progress: Callable | None = None, log: Callable[[str], None] = print) -> dict:
    """Train (or resume) the ensemble members and the RGB-only model; write the ensemble directory."""
    d, device, created = init_distributed(settings.device)
    try:
        return _train(data_dir, out_dir, settings, d, device, progress, log)
    finally:
        if created:
            dist.destroy_process_group()


def _train(data_dir, out_dir, settings: TrainSettings, d: Dist, device: torch.device, progress, log) -> dict:
    if settings.threads:
        torch.set_num_threads(settings.threads)
    say = log if d.is_main else (lambda _msg: None)
    out = Path(out_dir)
    if d.is_main:
        ensure_writable_dir(out / "resume")
    d.barrier()
    train_arr, val_arr, manifest = load_training_data(data_dir, settings)
    stats = _split_stats(train_arr)
    say(f"data: {len(train_arr)} train / {len(val_arr)} val frames at {settings.resolution[0]}x{settings.resolution[1]}, "
        f"{settings.sets_per_image} sparse sets per image; device {device}, {d.world} process(es)")
    train_sets = SparseBank(train_arr.depth, settings.sets_per_image, settings.empty_sets, settings.density,
                            settings.seed + TRAIN_SETS_SEED_OFFSET, stretch=settings.stretch)
    val_sets = SparseBank(val_arr.depth, settings.val_sets_per_image, settings.empty_sets, settings.density,
                          settings.seed + VAL_SETS_SEED_OFFSET)
    val_ids = np.arange(len(val_sets))
    enc = depth_encoding(settings.sparse_encoding)
    train_split, val_split = _to_split(train_arr, train_sets, enc), _to_split(val_arr, val_sets, enc)
    base_info = {"profile": settings.profile, "resolution": list(settings.resolution), "depth_encoding": enc,
                 "data_manifest_hash": manifest_hash(manifest), "data_dir": str(data_dir),
                 "train_frames": len(train_arr), "val_frames": len(val_arr), "settings": settings.run_key()}
    models = [(f"member_{k}", settings.seed + k) for k in range(settings.members)]
    if settings.rgb_only:
        models.append((RGB_ONLY, settings.seed + RGB_ONLY_SEED_OFFSET))
    summaries = []
    for name, seed in models:
        if name == RGB_ONLY:
            empty = SparseBank(train_arr.depth, settings.sets_per_image, 0, settings.density, 0, empty_only=True)
            tr = _to_split(train_arr, empty, enc)
            va = _to_split(val_arr, SparseBank(val_arr.depth, 1, 1, settings.density, 0, empty_only=True), enc)
            ids = np.arange(len(va.bank))
        else:
            tr, va, ids = train_split, val_split, val_ids
        summaries.append(train_model(name, seed, tr, va, ids, settings, stats, out, d, device, progress, say, base_info))
    result = {"profile": settings.profile, "resolution": list(settings.resolution), "parameters_per_model":
              count_parameters(DepthUNet(settings.widths, settings.sparse_channels,
                                                   convs_per_stage=settings.convs_per_stage)),
              "data_manifest_hash": base_info["data_manifest_hash"], "models": summaries,
              "train_seconds": float(sum(s["train_seconds"] for s in summaries)), "world_size": d.world}
    if d.is_main:
        members = [s["model"] for s in summaries if s["model"] != RGB_ONLY]
        info = {"profile": settings.profile, "resolution": list(settings.resolution),
                "data_manifest_hash": base_info["data_manifest_hash"],
                "seeds": {s["model"]: s["seed"] for s in summaries},
                "val_loss": {s["model"]: s["best_val_loss"] for s in summaries}}
        write_ensemble_index(out, members, RGB_ONLY if settings.rgb_only else None, info)
        metrics = validation_metrics(out, data_dir, touches=(0, 25), limit=settings.max_frames)
        result["val_metrics"] = metrics
        for n, m in metrics["touches"].items():
            log(f"val ({metrics['frames']} frames), ensemble mean with {n} random touches: AbsRel {m['abs_rel']:.4f}  "
                f"RMSE {m['rmse'] * 1e3:.2f} mm  delta1 {m['delta1']:.3f}")
        if metrics.get("rgb_only"):
            m = metrics["rgb_only"]
            log(f"val, RGB-only model: AbsRel {m['abs_rel']:.4f}  RMSE {m['rmse'] * 1e3:.2f} mm  delta1 {m['delta1']:.3f}")
        write_ensemble_index(out, members, RGB_ONLY if settings.rgb_only else None, {**info, "val_metrics": metrics})
        write_json(out / "training_log.json", result)
    d.barrier()
    return result


def validation_metrics(ensemble_dir: str | os.PathLike, data_dir: str | os.PathLike, touches: tuple[int, ...] = (0, 25),
                       split: str = "val", seed: int = 0, limit: int | None = None) -> dict:
    """Mean AbsRel / RMSE (m) of the ensemble mean with ``touches`` random ground-truth points, and of the RGB-only model."""
    from .ensemble import Ensemble, load_rgb_only
    from .metrics import depth_metrics

    ens = Ensemble.load(ensemble_dir)
    arr = load_split(data_dir, split, ens.resolution, limit=limit)
    out: dict[str, Any] = {"split": split, "frames": len(arr), "touches": {}}
    for n in touches:
        rows = []
        for i in range(0, len(arr), 16):
            rgbs = list(arr.rgb[i:i + 16])
            pts = []
            for j, depth in enumerate(arr.depth[i:i + 16]):
                flat = random_indices(depth, n, np.random.default_rng([seed, i + j, n]))
                v, u = np.divmod(flat, depth.shape[1])
                pts.append(np.stack([u, v, depth.reshape(-1)[flat]], 1).astype(np.float64))
            preds = ens.predict_batch(rgbs, pts, gradient=False)
            rows.extend(depth_metrics(p.depth, g) for p, g in zip(preds, arr.depth[i:i + 16]))
        out["touches"][str(n)] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    try:
        rgb_only = load_rgb_only(ensemble_dir)
        preds = np.concatenate([rgb_only.predict_depth_batch(list(arr.rgb[i:i + 16])) for i in range(0, len(arr), 16)])
        rows = [depth_metrics(p, g) for p, g in zip(preds, arr.depth)]
        out["rgb_only"] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    except CheckpointError:
        out["rgb_only"] = None
    return out
