"""The on-disk RGB-D dataset: one compressed .npz per frame, split folders, and a manifest.

Layout of a dataset directory::

    manifest.json          format, resolution, per-split frame lists, how it was made
    train/000000.npz ...   rgb uint8 (H, W, 3); depth float32 (H, W) metres, NaN invalid;
    val/...                valid bool (H, W); intrinsics float64 [fx, fy, cx, cy];
    test/...               scene str (JSON scene dict, '' for imported data); seed, view int

Frames are written atomically and the manifest last, so a run that dies leaves only whole
frames, and a re-run skips them. ``np.load(..., allow_pickle=False)`` reads them: no code runs.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..io_utils import atomic_write, read_json

FORMAT = "probemde-dataset"
VERSION = 1
SPLITS = ("train", "val", "test")
FRAME_KEYS = ("rgb", "depth", "valid", "intrinsics", "scene", "seed", "view")


@dataclass
class FrameRecord:
    """One RGB-D frame with its intrinsics and (for simulated data) the scene that made it."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    scene_json: str = ""
    seed: int = -1
    view: int = -1

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth) & (self.depth > 0)


def frame_name(split: str, index: int) -> str:
    """Relative path of frame ``index`` of ``split`` inside a dataset directory."""
    return f"{split}/{index:06d}.npz"


def write_frame(path: str | os.PathLike, frame: FrameRecord) -> None:
    """Write one frame atomically (never a half file, even on a full disk)."""
    if frame.rgb.dtype != np.uint8 or frame.rgb.ndim != 3 or frame.rgb.shape[2] != 3:
        raise DatasetError(f"rgb must be (H, W, 3) uint8, got {frame.rgb.shape} {frame.rgb.dtype}")
    if frame.depth.shape != frame.rgb.shape[:2]:
        raise DatasetError(f"depth {frame.depth.shape} does not match rgb {frame.rgb.shape[:2]}")

    def _write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, rgb=frame.rgb, depth=frame.depth.astype(np.float32), valid=frame.valid,
                intrinsics=np.asarray(frame.intrinsics, dtype=np.float64).reshape(4),
                scene=np.array(frame.scene_json), seed=np.int64(frame.seed), view=np.int64(frame.view),
            )

    atomic_write(path, _write)


def read_frame(path: str | os.PathLike) -> FrameRecord:
    """Read one frame; a truncated or foreign file raises DatasetError naming it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in FRAME_KEYS if k not in z.files]
            if missing:
                raise DatasetError(f"frame '{path}' lacks {', '.join(missing)}")
            return FrameRecord(z["rgb"], z["depth"], z["intrinsics"], str(z["scene"]), int(z["seed"]), int(z["view"]))
    except DatasetError:
        raise
    except FileNotFoundError:
        raise DatasetError(f"frame '{path}' is missing") from None
    except Exception as exc:  # zipfile/np errors on corrupt data come in many types
        raise DatasetError(f"frame '{path}' is unreadable ({type(exc).__name__}: {exc})") from None


def frame_is_complete(path: str | os.PathLike) -> bool:
    """True when ``path`` holds a whole, readable frame (used to resume interrupted runs)."""
    if not os.path.isfile(path):
        return False
    try:
        read_frame(path)
    except DatasetError:
        return False
    return True


def new_manifest(source: str, resolution: tuple[int, int], **details) -> dict:
    """A manifest skeleton; ``details`` records how the data was made (arguments, seeds)."""
    return {"format": FORMAT, "version": VERSION, "source": source,
            "resolution": [int(resolution[0]), int(resolution[1])],
            "splits": {s: [] for s in SPLITS}, **details}


def write_manifest(root: str | os.PathLike, manifest: dict) -> None:
    def _write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(manifest, fh, indent=1)
            fh.write("\n")

    atomic_write(Path(root) / "manifest.json", _write)


def read_json_manifest_raw(root: str | os.PathLike) -> dict:
    """The manifest as stored, complete or not (for resuming); DatasetError if unreadable."""
    try:
        m = read_json(Path(root) / "manifest.json", "dataset manifest")
    except Exception as exc:
        raise DatasetError(str(exc)) from None
    if not isinstance(m, dict):
        raise DatasetError(f"'{root}/manifest.json' is not a ProbeMDE dataset manifest")
    return m


def read_manifest(root: str | os.PathLike) -> dict:
    """Read and check a complete dataset's manifest; raise DatasetError with what is wrong."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset directory '{root}' does not exist")
    if not (root / "manifest.json").is_file():
        raise DatasetError(f"'{root}' is not a ProbeMDE dataset (no manifest.json); create one with "
                           "`probemde generate` or `probemde import`")
    m = read_json_manifest_raw(root)
    if m.get("format") != FORMAT:
        raise DatasetError(f"'{root}/manifest.json' is not a ProbeMDE dataset manifest")
    if m.get("version") != VERSION:
        raise DatasetError(f"dataset '{root}' has format version {m.get('version')}, this ProbeMDE reads {VERSION}")
    if not m.get("complete", False):
        raise DatasetError(f"dataset '{root}' is incomplete (an interrupted run?); "
                           "re-run the same command to finish it")
    return m


def manifest_hash(manifest: dict) -> str:
    """Short content hash of what a model was trained on (resolution + frame lists + provenance)."""
    keyed = {k: manifest[k] for k in ("resolution", "splits", "source") if k in manifest}
    return hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class SplitArrays:
    """A whole split in memory: what training and evaluation iterate over."""

    rgb: np.ndarray          # (N, H, W, 3) uint8
    depth: np.ndarray        # (N, H, W) float32 metres, NaN invalid
    intrinsics: np.ndarray   # (N, 4) fx, fy, cx, cy
    seeds: np.ndarray        # (N,) scene seeds (-1 for imported)

    def __len__(self) -> int:
        return len(self.rgb)


def load_split(root: str | os.PathLike, split: str, resolution: tuple[int, int] | None = None,
               limit: int | None = None) -> SplitArrays:
    """Load every frame of ``split``; check it matches ``resolution`` (W, H) when given."""
    if split not in SPLITS:
        raise DatasetError(f"unknown split '{split}' (expected one of {', '.join(SPLITS)})")
    m = read_manifest(root)
    res = tuple(m["resolution"])
    if resolution is not None and tuple(resolution) != res:
        raise DatasetError(f"dataset '{root}' is {res[0]}x{res[1]} but {resolution[0]}x{resolution[1]} "
                           "is needed; regenerate it with --resolution or pick the matching profile")
    names = m["splits"].get(split, [])[: limit if limit is not None else None]
    if not names:
        raise DatasetError(f"dataset '{root}' has no '{split}' frames")
    frames = [read_frame(Path(root) / n) for n in names]
    for n, f in zip(names, frames):
        if f.rgb.shape[:2] != (res[1], res[0]):
            raise DatasetError(f"frame '{n}' is {f.rgb.shape[1]}x{f.rgb.shape[0]}, manifest says {res[0]}x{res[1]}")
    return SplitArrays(
        rgb=np.stack([f.rgb for f in frames]),
        depth=np.stack([f.depth for f in frames]).astype(np.float32),
        intrinsics=np.stack([np.asarray(f.intrinsics, np.float64) for f in frames]),
        seeds=np.array([f.seed for f in frames], dtype=np.int64),
    )
