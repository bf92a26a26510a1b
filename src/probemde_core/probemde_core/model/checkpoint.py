"""Model checkpoints: a safetensors weights file plus a JSON config beside it; never pickle.

One model is ``<stem>.safetensors`` + ``<stem>.json``. The JSON records what is needed to rebuild
and trust the weights: architecture (widths), resolution, depth encoding, profile, training seed,
the dataset's manifest hash, the validation loss and epoch of the kept weights, and the
weights file's SHA-256 (so a swapped or corrupted file is caught before use). An ensemble
directory adds ``ensemble.json`` naming its member stems and the RGB-only model's stem.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ..errors import CheckpointError, ProbeMDEError
from ..io_utils import atomic_write, read_json, write_json
from .unet import DepthUNet, build_unet, check_architecture
from ..validation import check_float, check_int, shown

FORMAT = "probemde-checkpoint"
ENSEMBLE_FORMAT = "probemde-ensemble"
VERSION = 1
ENSEMBLE_INDEX = "ensemble.json"


def _stem(path: str | os.PathLike) -> Path:
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".json", ".safetensors") else p


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_tensors(path: str | os.PathLike, tensors: dict[str, torch.Tensor],
                 metadata: dict[str, str] | None = None) -> Path:
    """Write a safetensors file atomically (contiguous CPU copies of ``tensors``)."""
    flat = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    return atomic_write(path, lambda tmp: save_file(flat, tmp, metadata=metadata))


def load_tensors(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Read a safetensors file; raise CheckpointError naming it if it is missing or corrupt."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"weights file '{p}' does not exist")
    try:
        return load_file(str(p), device="cpu")
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"weights file '{p}' is corrupt or not safetensors ({exc})") from None


def save_checkpoint(path: str | os.PathLike, model: DepthUNet, config: dict[str, Any]) -> tuple[Path, Path]:
    """Save ``model``'s weights and ``config`` (plus architecture and weights hash) as <stem>.{safetensors,json}."""
    stem = _stem(path)
    weights = stem.with_suffix(".safetensors")
    save_tensors(weights, model.state_dict())
    meta = {"format": FORMAT, "version": VERSION, **config, "architecture": model.architecture(),
            "weights_file": weights.name, "weights_sha256": file_sha256(weights)}
    cfg = write_json(stem.with_suffix(".json"), meta)
    return weights, cfg


def _read_header(path: Path, fmt: str, what: str) -> dict[str, Any]:
    """A ProbeMDE JSON file of format ``fmt`` and this VERSION; CheckpointError naming ``what`` otherwise."""
    try:
        doc = read_json(path, what)
    except ProbeMDEError as exc:
        raise CheckpointError(str(exc)) from None
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        raise CheckpointError(f"'{path}' is not a ProbeMDE {what}")
    if doc.get("version") != VERSION:
        raise CheckpointError(f"{what} '{path}' has version {doc.get('version')}, this ProbeMDE reads {VERSION}")
    return doc


def read_checkpoint_config(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON config of a checkpoint (``path`` = stem, .json or .safetensors), checked for format."""
    cfg_path = _stem(path).with_suffix(".json")
    if not cfg_path.is_file():
        raise CheckpointError(f"checkpoint config '{cfg_path}' does not exist")
    cfg = _read_header(cfg_path, FORMAT, "checkpoint config")
    for key in ("architecture", "resolution", "depth_encoding", "weights_sha256"):
        if key not in cfg:
            raise CheckpointError(f"checkpoint config '{cfg_path}' lacks '{key}'")
    try:
        check_config_values(cfg)
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint config '{cfg_path}': {exc}") from None
    return cfg


#: the largest network input side a checkpoint may name [px]
MAX_NETWORK_SIDE = 4096
#: what each key of a checkpoint's depth_encoding may hold (sparse.depth_encoding writes them)
_SPARSE_KINDS, _OUTPUTS = ("linear", "log"), ("log_metres",)


def check_config_values(cfg: dict[str, Any]) -> None:
    """ValueError naming the key for a checkpoint config value of the wrong type, size or range: resolution
    [W, H] within MAX_NETWORK_SIDE, depth_encoding with its four keys, the architecture (unet.check_architecture),
    weights_sha256 and weights_file strings."""
    res = cfg["resolution"]
    if not isinstance(res, list) or len(res) != 2:
        raise ValueError(f"'resolution' must be [width, height], got {shown(res)}")
    for side in res:
        check_int(side, "'resolution' side", 1, MAX_NETWORK_SIDE)
    enc = cfg["depth_encoding"]
    if not isinstance(enc, dict) or enc.get("sparse") not in _SPARSE_KINDS or enc.get("output") not in _OUTPUTS:
        raise ValueError(f"'depth_encoding' must name sparse ({' or '.join(_SPARSE_KINDS)}) and output "
                         f"({' or '.join(_OUTPUTS)}), got {shown(enc, 120)}")
    check_float(enc.get("scale_m"), "'depth_encoding' scale_m", 0.0, 10.0, lo_open=True, unit="m")
    check_float(enc.get("unobserved"), "'depth_encoding' unobserved", -1e3, 1e3)
    for key in ("weights_sha256", "weights_file"):
        if not isinstance(cfg.get(key, ""), str):
            raise ValueError(f"'{key}' must be a string, got {shown(cfg[key])}")
    check_architecture(cfg["architecture"])


def load_checkpoint(path: str | os.PathLike, expect: dict[str, Any] | None = None) -> tuple[DepthUNet, dict[str, Any]]:
    """Rebuild the network of a checkpoint and load its weights (eval mode, CPU, float32).

    ``expect``: config keys that must match (e.g. resolution, architecture); a mismatch, a weights
    file whose hash differs from the config, or tensors that do not fit raise CheckpointError.
    """
    stem = _stem(path)
    cfg = read_checkpoint_config(stem)
    weights = stem.parent / cfg.get("weights_file", stem.name + ".safetensors")
    for key, value in (expect or {}).items():
        if _normal(cfg.get(key)) != _normal(value):
            raise CheckpointError(f"checkpoint '{stem}.json' has {key}={cfg.get(key)!r}, expected {value!r}")
    if not weights.is_file():
        raise CheckpointError(f"weights file '{weights}' does not exist")
    if file_sha256(weights) != cfg["weights_sha256"]:
        raise CheckpointError(f"weights file '{weights}' does not match its config (SHA-256 differs): "
                              "corrupt, or from another training run")
    tensors = load_tensors(weights)
    bad = next((name for name, t in tensors.items() if t.is_floating_point() and not bool(t.isfinite().all())), None)
    if bad is not None:       # a diverged training run: every prediction would be NaN
        raise CheckpointError(f"weights file '{weights}' holds non-finite values (tensor '{bad}'): a diverged or "
                              "corrupted training run")
    with torch.device("meta"):                        # the shapes alone: no memory until they fit the weights
        shapes = {k: tuple(v.shape) for k, v in build_unet(cfg["architecture"]).state_dict().items()}
    misfit = next((k for k in sorted(set(shapes) | set(tensors)) if k not in shapes or k not in tensors
                   or shapes[k] != tuple(tensors[k].shape)), None)
    if misfit is not None:
        raise CheckpointError(f"weights file '{weights}' does not fit the architecture of '{stem}.json': tensor "
                              f"'{misfit}' is {tuple(tensors[misfit].shape) if misfit in tensors else 'absent'} in "
                              f"the weights, {shapes.get(misfit, 'absent')} in the architecture")
    model = build_unet(cfg["architecture"])
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0:2]
        raise CheckpointError(f"weights file '{weights}' does not fit the {cfg['architecture']} network: "
                              f"{' '.join(first)}") from None
    return model.eval(), cfg


def _normal(value: Any) -> Any:
    """Compare tuples and lists alike (JSON has only lists)."""
    if isinstance(value, (list, tuple)):
        return [_normal(v) for v in value]
    if isinstance(value, dict):
        return {k: _normal(v) for k, v in value.items()}
    return value


def write_ensemble_index(directory: str | os.PathLike, members: list[str], rgb_only: str | None,
                         info: dict[str, Any]) -> Path:
    """Write ``ensemble.json``: which checkpoint stems form the ensemble and the RGB-only model."""
    return write_json(Path(directory) / ENSEMBLE_INDEX, {"format": ENSEMBLE_FORMAT, "version": VERSION,
                                                        "members": members, "rgb_only": rgb_only, **info})


def read_ensemble_index(directory: str | os.PathLike) -> dict[str, Any]:
    """Read and check ``ensemble.json`` of an ensemble directory."""
    d = Path(directory)
    if not d.is_dir():
        raise CheckpointError(f"ensemble directory '{d}' does not exist")
    p = d / ENSEMBLE_INDEX
    if not p.is_file():
        raise CheckpointError(f"'{d}' is not a ProbeMDE ensemble (no {ENSEMBLE_INDEX}); "
                              "train one with `probemde train`")
    idx = _read_header(p, ENSEMBLE_FORMAT, "ensemble index")
    if not isinstance(idx.get("members"), list) or not idx["members"]:
        raise CheckpointError(f"ensemble index '{p}' lists no members")
    for name in idx["members"] + ([idx["rgb_only"]] if idx.get("rgb_only") is not None else []):
        if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
            raise CheckpointError(f"ensemble index '{p}' names a model {shown(name)}: expected the stem of a "
                                  "checkpoint in its directory")
    return idx
