"""The per-model training loop: Adam on the scale-invariant loss (+ the variance head's NLL), best-validation weights
kept."""
from __future__ import annotations

import math
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..model.checkpoint import load_checkpoint, save_checkpoint
from ..model.ensemble import resolve_ensemble_dir
from ..errors import ProbeMDEError
from .losses import gaussian_nll_per_image, scale_invariant_loss_per_image
from ..precision import resolve_precision
from ..model.unet import DepthUNet
from .baseline import RGB_ONLY
from .batches import _batches, _Split
from .distributed import Dist
from .profile import TrainSettings
from .resume import _load_optimizer, _load_state, _save_state


def _forward(net: torch.nn.Module, rgb: torch.Tensor, s: torch.Tensor, heteroscedastic: bool):
    """The network's log depth, or (log depth, log variance) for a heteroscedastic member."""
    return net(rgb, s, with_log_variance=True) if heteroscedastic else net(rgb, s)


def _loss(outputs, gt: torch.Tensor, nll_weight: torch.Tensor | None = None) -> torch.Tensor:
    """Per-sample loss: the paper's scale-invariant loss, plus for a heteroscedastic member's (log depth, log
    variance) the Gaussian NLL of the variance head around the detached mean (weighted per sample, default 1)."""
    if isinstance(outputs, torch.Tensor):
        return scale_invariant_loss_per_image(outputs, gt)
    log_depth, log_variance = outputs
    nll = gaussian_nll_per_image(log_depth.detach(), log_variance, gt)
    if nll_weight is not None:
        nll = nll * nll_weight.to(nll.device)
    return scale_invariant_loss_per_image(log_depth, gt) + nll


def _layout(settings: TrainSettings) -> torch.memory_format:
    """The memory format the model and its image inputs are trained in."""
    return torch.channels_last if settings.channels_last else torch.contiguous_format


def _inputs(split: _Split, samples: np.ndarray, device: torch.device, layout: torch.memory_format):
    """(rgb, S, gt) of ``samples``, the network's inputs in ``layout``."""
    rgb, s, gt = split.batch(samples, device)
    return rgb.contiguous(memory_format=layout), s.contiguous(memory_format=layout), gt


def _evaluate(model: torch.nn.Module, split: _Split, ids: np.ndarray, batch: int, d: Dist, device: torch.device,
              heteroscedastic: bool, layout: torch.memory_format = torch.contiguous_format) -> float:
    """Mean per-sample training loss over ``ids`` (shared across ranks), fp32."""
    model.eval()
    total, count = 0.0, 0.0
    mine = ids[d.rank::d.world]
    with torch.no_grad():
        for i in range(0, len(mine), batch):
            rgb, s, gt = _inputs(split, mine[i:i + batch], device, layout)
            per = _loss(_forward(model, rgb, s, heteroscedastic), gt)
            total += float(per.sum())
            count += len(per)
    total, count = d.all_sum([total, count])
    model.train()
    return total / max(count, 1.0)


def _freeze_onto(model: DepthUNet, source: Path, settings: TrainSettings) -> None:
    """Load a trained member's weights into ``model`` and freeze them: only its variance head is left to train.

    A head the member already has is dropped, so a member with a ``local`` head can get a ``context`` one."""
    trained, cfg = load_checkpoint(source)
    if cfg.get("resolution") != list(settings.resolution) or trained.widths != model.widths \
            or trained.convs_per_stage != model.convs_per_stage or trained.sparse_channels != model.sparse_channels:
        raise ProbeMDEError(f"--heads-on: '{source}.json' ({cfg.get('architecture')}, {cfg.get('resolution')}) is not "
                            f"the profile's network at {settings.resolution[0]}x{settings.resolution[1]}")
    head = set(model.variance_head_parameters())
    old_head = set(trained.variance_head_parameters())
    weights = {k: v for k, v in trained.state_dict().items() if k not in old_head}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if unexpected or set(missing) != head:
        raise ProbeMDEError(f"--heads-on: '{source}' does not fit (missing {sorted(set(missing) - head)}, "
                            f"unexpected {sorted(unexpected)})")
    for n, p in model.named_parameters():
        p.requires_grad_(n in head)


def _init_onto(model: DepthUNet, source: Path) -> None:
    """Start ``model`` from a trained model of the same widths (at any resolution): every weight it shares.

    A variance head the source lacks keeps its fresh initialisation; anything else that does not fit is an error."""
    trained, cfg = load_checkpoint(source)
    if trained.widths != model.widths or trained.convs_per_stage != model.convs_per_stage \
            or trained.sparse_channels != model.sparse_channels:
        raise ProbeMDEError(f"--init-from: '{source}.json' ({cfg.get('architecture')}) is not the profile's network "
                            f"(widths {model.widths}, {model.convs_per_stage} conv(s) per stage, "
                            f"{model.sparse_channels} sparse channels)")
    head = set(model.variance_head_parameters())
    weights = {k: v for k, v in trained.state_dict().items() if k in model.state_dict()}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if not set(missing) <= head:
        raise ProbeMDEError(f"--init-from: '{source}' does not fit (missing {sorted(set(missing) - head)})")


def train_model(name: str, seed: int, train: _Split, val: _Split, val_ids: np.ndarray, settings: TrainSettings,
                stats: tuple, out: Path, d: Dist, device: torch.device, progress: Callable | None,
                log: Callable[[str], None], base_info: dict) -> dict:
    """Train one model (or resume it) and write its kept weights; returns its summary."""
    run_key = {**settings.run_key(), "model": name, "model_seed": seed}
    state = _load_state(out, name, run_key)
    torch.manual_seed(seed)
    heteroscedastic = settings.heteroscedastic and name != RGB_ONLY
    model = DepthUNet(settings.widths, settings.sparse_channels, init_log_depth=stats[2],
                      **settings.unet_options(heteroscedastic))
    with torch.no_grad():
        model.rgb_mean.copy_(torch.tensor(stats[0]).view(1, 3, 1, 1))
        model.rgb_std.copy_(torch.tensor(stats[1]).view(1, 3, 1, 1))
    if settings.init_from:
        _init_onto(model, resolve_ensemble_dir(settings.init_from) / name)
    if settings.heads_on and heteroscedastic:
        _freeze_onto(model, resolve_ensemble_dir(settings.heads_on) / name, settings)
    layout = _layout(settings)
    model.to(device, memory_format=layout)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=settings.lr)
    history: list[dict] = []
    start, best_val, best_epoch = 0, math.inf, -1
    done, partial = 0, {}                          # batches of epoch start + 1 already trained (a mid-epoch state)
    best = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if state is not None:
        t = state["_tensors"]
        model.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("model.")})
        best = {k[5:]: v for k, v in t.items() if k.startswith("best.")}
        _load_optimizer(opt, t, state["optimizer"])
        start, best_val, best_epoch = int(state["epoch"]), float(state["best_val_loss"]), int(state["best_epoch"])
        history = list(state["history"])
        done, partial = int(state.get("batches", 0)), dict(state.get("partial", {}))
        if start < settings.epochs:
            where = f"in epoch {start + 1} after batch {done}" if done else f"after epoch {start}"
            log(f"{name}: resuming {where} (best val {best_val:.5f} at epoch {best_epoch})")
    net = model
    if d.active:
        net = torch.nn.parallel.DistributedDataParallel(model,
                                                        device_ids=[device.index] if device.type == "cuda" else None)
    autocast = (torch.autocast(device_type=device.type, dtype=torch.bfloat16)
                if resolve_precision(settings.precision, device) == "bf16" else nullcontext())
    n_samples = len(train.bank)
    # within-epoch states need no collective: single-process runs only (DDP epochs are short)
    save_every_s = settings.save_every_s if d.world == 1 else 0.0
    for epoch in range(start, settings.epochs):
        skip = done if epoch == start else 0
        earlier_s = float(partial.get("seconds", 0.0)) if skip else 0.0
        t0 = last_save = time.perf_counter()
        order = np.random.default_rng([seed, epoch]).permutation(n_samples)
        batches = _batches(order, settings.batch_size, d.world)
        bar = progress(total=len(batches), desc=f"{name} epoch {epoch + 1}/{settings.epochs}", unit="batch") \
            if (progress and d.is_main) else None
        total, count = 0.0, 0
        if skip and d.is_main:
            total, count = float(partial.get("loss_sum", 0.0)), int(partial.get("samples", 0))
        if bar is not None and skip:
            bar.update(skip)
        net.train()
        for b, gb in enumerate(batches[skip:], start=skip + 1):
            mine = gb[d.rank::d.world]
            rgb, s, gt = _inputs(train, mine, device, layout)
            with autocast:
                outputs = _forward(net, rgb, s, heteroscedastic)
            # the variance head learns the error at the true scale only: a depth stretch is absent at test time
            per = _loss(outputs, gt, torch.from_numpy(train.true_scale(mine)) if heteroscedastic else None)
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
            now = time.perf_counter()
            if save_every_s > 0 and now - last_save >= save_every_s and b < len(batches):
                _save_state(out, name, epoch, model, opt, best,
                            {"run_key": run_key, "best_val_loss": best_val, "best_epoch": best_epoch,
                             "history": history}, batches=b,
                            partial={"loss_sum": total, "samples": count, "seconds": earlier_s + now - t0})
                log(f"{name} epoch {epoch + 1}/{settings.epochs}: state saved after batch {b}/{len(batches)} "
                    f"(train {total / max(count, 1):.5f} so far)")
                last_save = time.perf_counter()
        if bar is not None:
            bar.close()
        total, count = d.all_sum([total, float(count)])
        train_loss = total / max(count, 1.0)
        val_loss = _evaluate(model, val, val_ids, max(settings.batch_size, 8), d, device, heteroscedastic, layout)
        if not math.isfinite(train_loss):
            raise ProbeMDEError(f"{name}: training diverged (loss {train_loss}) in epoch {epoch + 1}")
        improved = val_loss < best_val
        if improved:
            best_val, best_epoch = val_loss, epoch + 1
            best = {k: v.detach().clone() for k, v in model.state_dict().items()}
        secs = earlier_s + time.perf_counter() - t0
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
        final = DepthUNet(settings.widths, settings.sparse_channels, **settings.unet_options(heteroscedastic))
        final.load_state_dict({k: v.cpu() for k, v in best.items()})
        save_checkpoint(out / name, final, {**base_info, "model": name,
                                            "kind": "rgb_only" if name == RGB_ONLY else "member",
                                            "seed": seed, "val_loss": best_val, "epoch": best_epoch})
    d.barrier()
    return summary
