"""Making datasets: rendering simulated airway scenes, and importing a lab's own RGB-D pairs.

Both write the format of ``dataset.py``. Generation is resumable: frames are written atomically,
the manifest records the arguments up front and is marked complete only at the end, so re-running
an interrupted command skips every whole frame and refuses a directory made with other arguments.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from . import dataset as ds
from ..camera import DEFAULT_FOV_DEG, PinholeCamera
from ..config import load_yaml, split_seed_ranges
from ..errors import DatasetError, ProbeMDEError
from ..io_utils import ensure_writable_dir
from ..sim.scene import DEFAULT_SCENE_KIND, make_scene, render_views, scene_to_json

Tracker = Callable[[Iterable, int], Iterable]


def _no_progress(it: Iterable, total: int) -> Iterable:
    return it


def split_counts(n_scenes: int) -> dict[str, int]:
    """How many of ``n_scenes`` go to train/val/test, from config/dataset.yaml split_fractions."""
    frac = load_yaml("dataset.yaml")["split_fractions"]
    if n_scenes < 3:
        return {"train": n_scenes, "val": 0, "test": 0}
    val = max(1, round(n_scenes * float(frac["val"])))
    test = max(1, round(n_scenes * float(frac["test"])))
    return {"train": n_scenes - val - test, "val": val, "test": test}


def scene_seeds(n_scenes: int, seed: int) -> dict[str, list[int]]:
    """Scene seeds per split: ``first + seed + i`` inside each split's disjoint seed range."""
    ranges = split_seed_ranges()
    out = {}
    for split, count in split_counts(n_scenes).items():
        lo, hi = ranges[split]
        if lo + seed + count > hi:
            raise ProbeMDEError(f"--seed {seed} with {count} {split} scenes leaves the {split} seed range "
                                f"[{lo}, {hi}) of config/dataset.yaml")
        out[split] = list(range(lo + seed, lo + seed + count))
    return out


def _prepare(out: Path, manifest: dict) -> dict:
    """Start or resume a dataset directory; refuse one that holds a different dataset."""
    ensure_writable_dir(out)
    path = out / "manifest.json"
    if path.exists():
        try:
            old = ds.read_json_manifest_raw(out)
        except DatasetError:
            old = None
        keys = ("format", "version", "source", "resolution", "splits", "arguments")
        if old is None or any(old.get(k) != manifest.get(k) for k in keys):
            raise DatasetError(f"'{out}' already holds a different dataset; choose another --out or delete it")
    else:
        others = [p for p in out.iterdir() if not p.name.startswith(".")]
        if others:
            raise DatasetError(f"'{out}' is not empty and holds no ProbeMDE dataset; choose an empty --out")
    ds.write_manifest(out, {**manifest, "complete": False})
    for split in ds.SPLITS:
        (out / split).mkdir(exist_ok=True)
    return manifest


def generate_dataset(out: str | os.PathLike, n_scenes: int, views: int, seed: int,
                     resolution: tuple[int, int], fov_deg: float = DEFAULT_FOV_DEG,
                     track: Tracker = _no_progress, scene_kind: str | Sequence[str] = DEFAULT_SCENE_KIND,
                     engine: str = "local", workers: int | None = 1, address: str | None = None) -> dict:
    """Render ``n_scenes`` scenes of the ``scene_kind`` source x ``views`` camera poses into a dataset at ``out``;
    return its manifest. Several scene specs (e.g. one per airway mesh) take the scenes of each split in turn.
    ``engine`` / ``workers`` / ``address``: where the scenes render (``engine.map_tasks``; one scene per task,
    each worker writing its frames into ``out``, which every worker must see)."""
    from ..engine import check_engine, map_tasks
    from ..sim.precompile import compile_kernels

    check_engine(engine, address)
    kinds = [scene_kind] if isinstance(scene_kind, str) else list(scene_kind)
    if not kinds:
        raise ProbeMDEError("no scene source given")
    if n_scenes <= 0 or views <= 0:
        raise ProbeMDEError(f"--scenes and --views must be positive, got {n_scenes} and {views}")
    if seed < 0:
        raise ProbeMDEError(f"--seed must be non-negative, got {seed}")
    out = Path(out)
    width, height = resolution
    seeds = scene_seeds(n_scenes, seed)
    for kind in kinds:                               # a bad source: one line, before anything is written
        make_scene(seeds[ds.SPLITS[0]][0], 0, kind=kind, fov_deg=fov_deg)
    jobs = [(split, i, s) for split in ds.SPLITS for i, s in enumerate(seeds[split])]
    manifest = ds.new_manifest(
        "generate", resolution, fov_deg=fov_deg,
        arguments={"scenes": n_scenes, "views": views, "seed": seed, "fov_deg": fov_deg,
                   **({"scene_kind": kinds[0] if len(kinds) == 1 else kinds} if kinds != [DEFAULT_SCENE_KIND]
                      else {})},
        scene_seeds=seeds,
    )
    for split, i, _ in jobs:
        manifest["splits"][split].extend(ds.frame_name(split, i * views + v) for v in range(views))
    _prepare(out, manifest)

    def render_scene(job: tuple[str, int, int]) -> int:
        """Write one scene's missing frames; how many it wrote."""
        split, i, scene_seed = job
        if not out.is_dir():
            raise DatasetError(f"{out} is not visible on this worker ({platform.node()}): generating on a cluster "
                               "needs --out on a filesystem every node shares")
        names = [ds.frame_name(split, i * views + v) for v in range(views)]
        todo = [v for v, n in enumerate(names) if not ds.frame_is_complete(out / n)]
        scenes = [make_scene(scene_seed, v, kind=kinds[i % len(kinds)], fov_deg=fov_deg) for v in todo]
        for v, scene, frame in zip(todo, scenes, render_views(scenes, width, height) if scenes else []):
            cam = frame.camera
            ds.write_frame(out / names[v], ds.FrameRecord(
                frame.rgb, frame.depth, np.array([cam.fx, cam.fy, cam.cx, cam.cy]), scene_to_json(scene), scene_seed, v))
        return len(todo)

    map_tasks(render_scene, jobs, engine=engine, workers=workers, address=address,
              progress=lambda it: track(it, len(jobs)), per_node=compile_kernels)     # per_node: Ray only
    manifest["complete"] = True
    ds.write_manifest(out, manifest)
    return manifest


# ---------------------------------------------------------------------------------------------- import
RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".npy", ".png", ".exr")


#: Deepest plausible depth of an imported frame [m]: endoscopic and room-scale RGB-D lie well within it, so a
#: larger value is a unit mistake (millimetres read as metres) or garbage, and the file is refused.
MAX_IMPORT_DEPTH_M = 10.0


def read_depth_file(path: Path, png_scale_m: float = 1e-3) -> np.ndarray:
    """Depth in metres from .npy (metres), 16-bit .png (units of ``png_scale_m``, default mm) or .exr (metres).

    Zero, negative and non-finite values become NaN (invalid, as REP 118 says); DatasetError for a depth beyond
    MAX_IMPORT_DEPTH_M.
    """
    return valid_depth(path, _load_depth(path, png_scale_m))


def valid_depth(path: Path, depth: np.ndarray) -> np.ndarray:
    """``depth`` [m] as float32 with zero, negative and non-finite values NaN; DatasetError naming ``path`` when a
    finite value lies beyond MAX_IMPORT_DEPTH_M."""
    finite = np.isfinite(depth)
    deepest = float(depth[finite].max()) if finite.any() else 0.0
    if deepest > MAX_IMPORT_DEPTH_M:
        raise DatasetError(f"depth '{path}' reaches {deepest:.3g} m, beyond the plausible {MAX_IMPORT_DEPTH_M:g} m "
                           "(a unit mistake? .npy and .exr hold metres, 16-bit PNG units of --png-depth-scale)")
    out = depth.astype(np.float32)
    out[~finite | (depth <= 0)] = np.nan
    return out


def _load_depth(path: Path, png_scale_m: float) -> np.ndarray:
    """The raw depth values of a depth file as a float64 (H, W) array [m] (nothing marked invalid yet)."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            depth = np.load(path, allow_pickle=False).astype(np.float64)
        except Exception as exc:
            raise DatasetError(f"cannot read depth '{path}': {exc}") from None
    elif suffix == ".exr":
        depth = _read_exr(path)
    else:
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if raw is None:
            raise DatasetError(f"cannot read depth image '{path}'")
        if raw.ndim == 3:
            raw = raw[..., 0]
        if raw.dtype != np.uint16:
            raise DatasetError(f"depth PNG '{path}' must be 16-bit (millimetres), got {raw.dtype}")
        depth = raw.astype(np.float64) * png_scale_m
    if depth.ndim != 2:
        raise DatasetError(f"depth '{path}' must be a 2-D array, got shape {depth.shape}")
    return depth


def _read_exr(path: Path) -> np.ndarray:
    """The depth channel (Z, else Y/R/first) of an OpenEXR file, in metres."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            channels = {k: v.pixels for k, v in f.channels().items()}
    except Exception as exc:
        raise DatasetError(f"cannot read EXR depth '{path}': {exc}") from None
    for name in ("Z", "depth", "Y", "R"):
        if name in channels:
            return np.asarray(channels[name], dtype=np.float64)
    first = np.asarray(next(iter(channels.values())), dtype=np.float64)
    return first[..., 0] if first.ndim == 3 else first


def _pair_files(rgb_dir: Path, depth_dir: Path) -> list[tuple[Path, Path]]:
    for d, what in ((rgb_dir, "--rgb"), (depth_dir, "--depth")):
        if not d.is_dir():
            raise DatasetError(f"{what} directory '{d}' does not exist")
    rgbs = {p.stem: p for p in sorted(rgb_dir.iterdir()) if p.suffix.lower() in RGB_SUFFIXES}
    depths = {p.stem: p for p in sorted(depth_dir.iterdir()) if p.suffix.lower() in DEPTH_SUFFIXES}
    if not rgbs:
        raise DatasetError(f"no RGB images ({', '.join(RGB_SUFFIXES)}) in '{rgb_dir}'")
    pairs = [(rgbs[k], depths[k]) for k in sorted(rgbs) if k in depths]
    if not pairs:
        raise DatasetError(f"no depth file in '{depth_dir}' has the name of an RGB image in '{rgb_dir}'")
    return pairs


def import_rgbd(rgb_dir: str | os.PathLike, depth_dir: str | os.PathLike, out: str | os.PathLike,
                intrinsics: Sequence[float] | None = None, fov_deg: float | None = None,
                resolution: tuple[int, int] | None = None, png_scale_m: float = 1e-3,
                track: Tracker = _no_progress, warn: Callable[[str], None] = lambda line: None) -> dict:
    """Turn RGB + depth pairs (matched by file stem) into a dataset; return its manifest.

    Depth values that are zero, negative or not finite are stored as NaN (invalid, REP 118); ``warn`` gets one
    line at the end if some maps held negative values (a sign of a wrong sign convention or offset). A depth
    beyond MAX_IMPORT_DEPTH_M or a map without one valid pixel is refused (DatasetError).

    ``intrinsics`` (fx, fy, cx, cy) are those of the source images; give them or ``fov_deg``.
    Frames are resized to ``resolution`` (W, H) if given (intrinsics scaled to match; depth by
    nearest neighbour so edges do not blend), and split in file order into contiguous
    train/val/test blocks (config split_fractions), so neighbouring video frames stay in one split.
    """
    import cv2

    pairs = _pair_files(Path(rgb_dir), Path(depth_dir))
    first = cv2.imread(str(pairs[0][0]), cv2.IMREAD_COLOR)
    if first is None:
        raise DatasetError(f"cannot read image '{pairs[0][0]}'")
    src_h, src_w = first.shape[:2]
    if intrinsics is None and fov_deg is None:
        raise DatasetError("give the camera intrinsics (--intrinsics fx,fy,cx,cy) or its field of view (--fov)")
    if intrinsics is not None and (len(intrinsics) != 4 or min(intrinsics[0], intrinsics[1]) <= 0):
        raise DatasetError("intrinsics must be four numbers fx,fy,cx,cy with positive focal lengths")
    width, height = resolution or (src_w, src_h)
    try:
        src_cam = PinholeCamera(src_w, src_h, *map(float, intrinsics)) if intrinsics is not None else \
            PinholeCamera.from_fov(src_w, src_h, fov_deg)
        cam = src_cam.scaled(width, height)
    except ValueError as exc:
        raise DatasetError(f"intrinsics of the {src_w}x{src_h} images: {exc}") from None
    counts = split_counts(len(pairs))
    bounds = np.cumsum([0, counts["train"], counts["val"], counts["test"]])
    out = Path(out)
    manifest = ds.new_manifest("import", (width, height), arguments={
        "rgb": str(Path(rgb_dir).resolve()), "depth": str(Path(depth_dir).resolve()),
        "intrinsics": [src_cam.fx, src_cam.fy, src_cam.cx, src_cam.cy], "png_scale_m": png_scale_m})
    names: list[tuple[str, tuple[Path, Path]]] = []
    for s, split in enumerate(ds.SPLITS):
        for j, pair in enumerate(pairs[bounds[s]:bounds[s + 1]]):
            names.append((ds.frame_name(split, j), pair))
            manifest["splits"][split].append(ds.frame_name(split, j))
    manifest["sources"] = {n: [p[0].name, p[1].name] for n, p in names}
    _prepare(out, manifest)
    negative = 0
    for name, (rgb_path, depth_path) in track(names, len(names)):
        if ds.frame_is_complete(out / name):
            continue
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"cannot read image '{rgb_path}'")
        raw = _load_depth(depth_path, png_scale_m)
        negative += bool((raw < 0).any())
        depth = valid_depth(depth_path, raw)
        if not (np.isfinite(depth) & (depth > 0)).any():        # nothing to train on, or a unit mistake
            raise DatasetError(f"'{depth_path.name}' has no valid depth (every pixel NaN, infinite or <= 0)")
        if bgr.shape[:2] != (src_h, src_w) or depth.shape != (src_h, src_w):
            raise DatasetError(f"'{rgb_path.name}' / '{depth_path.name}' are not both {src_w}x{src_h} "
                               "like the first pair")
        if (width, height) != (src_w, src_h):
            bgr = cv2.resize(bgr, (width, height), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
        ds.write_frame(out / name, ds.FrameRecord(bgr[..., ::-1].copy(), depth,
                                                  np.array([cam.fx, cam.fy, cam.cx, cam.cy])))
    if negative:
        warn(f"{negative} of {len(names)} depth maps hold negative depths, stored as NaN (invalid): check the "
             "depth's sign convention")
    manifest["complete"] = True
    ds.write_manifest(out, manifest)
    return manifest
