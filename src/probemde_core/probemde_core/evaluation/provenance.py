"""What produced a result: content hashes of the code, the configs and the weights, the precision and the compute
features that decide it, and (for information) the commit, the host and the engine.

A run directory's plan records this before its first row and every row records it where it ran, so a row from
other code, configs, weights or numerics is caught whatever machine or engine wrote it. Hashes are of file
contents, not of git: an uncommitted edit or an untracked new module changes them.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import platform
import subprocess
from functools import lru_cache
from pathlib import Path

#: the fields two results must share to be one configuration (the others say where and how they ran)
DECIDING = ("code", "config", "weights", "precision", "numerics")
#: suffixes of the files whose contents are the code (the two packages' sources and their data)
CODE_SUFFIXES = (".py", ".yaml", ".json", ".urdf", ".xml")

__all__ = ["DECIDING", "tree_hash", "code_hash", "config_hash", "weights_hash", "numerics", "provenance",
           "worker_provenance", "differences"]


def tree_hash(root: Path, suffixes: tuple[str, ...] | None = None) -> str:
    """sha256 over the relative paths and contents of the files under ``root`` (those ending in ``suffixes``
    when given), in sorted order; caches and compiled files are left out."""
    h = hashlib.sha256()
    root = Path(root)
    files = sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                   and not any(part.endswith(".egg-info") for part in p.parts)
                   and (suffixes is None or p.suffix in suffixes))
    for p in files:
        h.update(p.relative_to(root).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def code_hash() -> str:
    """The hash of the installed probemde_core and probemde_nodes packages' sources and of the plug-in modules
    loaded (``PROBEMDE_PLUGINS``: a lab's planner is code of the run too); once per process and plug-in set."""
    from ..plugins import plugin_names

    return _code_hash(tuple(plugin_names()))


@lru_cache(maxsize=None)
def _code_hash(plugins: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for name in ("probemde_core", "probemde_nodes", *plugins):   # found, not imported: the core has no ROS shell
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.origin:
            continue
        origin = Path(spec.origin).resolve()
        package = spec.submodule_search_locations is not None
        digest = tree_hash(origin.parent, CODE_SUFFIXES) if package else hashlib.sha256(origin.read_bytes()).hexdigest()
        h.update(name.encode() + b"\0" + digest.encode())
    return h.hexdigest()


def config_hash() -> str:
    """The hash of the config/ directory in use (``config.config_dir``)."""
    from ..config import config_dir

    return tree_hash(config_dir())


def weights_hash(directory: str | os.PathLike | None) -> str | None:
    """The hash of an ensemble directory's files (a path or a shipped name), or None without one."""
    if directory is None:
        return None
    from ..model.ensemble import resolve_ensemble_dir

    return tree_hash(resolve_ensemble_dir(directory))


@lru_cache(maxsize=None)
def numerics(device: str = "cpu", precision: str | None = None) -> dict:
    """What decides the numbers beyond the code: torch's version, the device and the CPU's vector capability and
    native bf16 (the same precision gives other bits on a CPU with other kernels); with precision 'portable' (the
    kernels pinned) only torch's version, the device and the pins."""
    import torch

    from ..precision import PORTABLE_ENV, native_bf16

    dev = torch.device(device)
    if precision == "portable":
        return {"torch": torch.__version__.split("+")[0], "device": dev.type,
                "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                "pinned": {k: os.environ.get(k, "") for k in PORTABLE_ENV}}
    out = {"torch": torch.__version__.split("+")[0], "device": dev.type,
           "cpu_capability": torch.backends.cpu.get_cpu_capability(), "bf16_native": native_bf16(dev)}
    if dev.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(dev)
    return out


@lru_cache(maxsize=None)
def _commit() -> dict:
    """The commit of the checkout this code runs from and whether src/ or config/ differ from it (information;
    the hashes decide), or {} outside a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return {}
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "src", "config"], cwd=_repo_root(here),
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


def _repo_root(here: Path) -> Path:
    """The top of the git checkout holding ``here`` (``here`` itself if git cannot say)."""
    done = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=here, capture_output=True, text=True,
                          timeout=10)
    return Path(done.stdout.strip()) if done.returncode == 0 else here


def provenance(weights: str | os.PathLike | None, precision: str | None, device: str = "cpu",
               engine: str | None = None) -> dict:
    """This process's provenance for results made with ``weights`` in ``precision`` on ``device``."""
    return {"code": code_hash(), "config": config_hash(), "weights": weights_hash(weights),
            "precision": precision, "numerics": numerics(str(device), precision), **_commit(),
            "host": platform.node(), "engine": engine}


def worker_provenance(weights_sha: str | None, precision: str | None, device: str = "cpu",
                      engine: str | None = None) -> dict:
    """The provenance of the process that ran a scene: its own code, configs and numerics, and the weights it was
    handed (hashed by the driver that loaded them; a cluster's workers need no copy of the files)."""
    return {**provenance(None, precision, device, engine), "weights": weights_sha}


def differences(expected: dict, found: dict) -> list[str]:
    """The DECIDING fields in which ``found`` differs from ``expected``, named for a message."""
    return [k for k in DECIDING if expected.get(k) != found.get(k)]
