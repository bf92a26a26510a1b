"""Resumable per-model state: model, Adam and best weights written atomically after every epoch (and, with
``batches`` > 0, within one: the batches of the next epoch already trained and their running loss)."""
from __future__ import annotations

from pathlib import Path

import torch

from ..model.checkpoint import file_sha256, load_tensors, save_tensors
from ..errors import CheckpointError, ProbeMDEError
from ..io_utils import read_json, write_json
from ..model.unet import DepthUNet

STATE_FORMAT = "probemde-train-state"


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors = {f"opt.{i}.{k}": (v if torch.is_tensor(v) else torch.tensor(v))
               for i, st in sd["state"].items() for k, v in st.items()}
    return tensors, {"param_groups": sd["param_groups"],
                     "state_keys": {str(i): list(st) for i, st in sd["state"].items()}}


def _load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state = {int(i): {k: tensors[f"opt.{i}.{k}"] for k in keys} for i, keys in meta["state_keys"].items()}
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def _state_paths(out: Path, name: str) -> Path:
    return out / "resume" / f"{name}.json"


def _save_state(out: Path, name: str, epoch: int, model: DepthUNet, opt: torch.optim.Optimizer,
                best: dict[str, torch.Tensor], info: dict, batches: int = 0, partial: dict | None = None) -> None:
    """Atomically record the state after ``epoch`` finished epochs and ``batches`` batches of the next (with
    ``partial``: its running loss sum, sample count and seconds so far): tensors first, then the JSON."""
    opt_t, opt_meta = _optimizer_tensors(opt)
    tensors = {**{f"model.{k}": v for k, v in model.state_dict().items()},
               **{f"best.{k}": v for k, v in best.items()}, **opt_t}
    weights = out / "resume" / (f"{name}.e{epoch}.b{batches}.safetensors" if batches else
                                f"{name}.e{epoch}.safetensors")
    save_tensors(weights, tensors)
    js = _state_paths(out, name)
    old = read_json(js).get("tensors") if js.is_file() else None
    within = {"batches": int(batches), "partial": dict(partial or {})} if batches else {}
    write_json(js, {"format": STATE_FORMAT, "model": name, "epoch": epoch, **within, "tensors": weights.name,
                    "tensors_sha256": file_sha256(weights), "optimizer": opt_meta, **info})
    if old and old != weights.name:
        (out / "resume" / old).unlink(missing_ok=True)


def _load_state(out: Path, name: str, run_key: dict) -> dict | None:
    """The saved state of model ``name`` (tensors under "_tensors"), None if absent; CheckpointError if unusable."""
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
