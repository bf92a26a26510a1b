"""Rendering throughput (RGB-D frames/s) and dataset size per 1000 frames.

    python -m bench.render [--frames N] [--threads T]
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import torch

from probemde_core.datagen import generate_dataset
from probemde_core.render import render_views
from probemde_core.scene import AirwayScene


def _fps(size: int, frames: int, views_per_batch: int, first_seed: int = 200000) -> float:
    scenes = [AirwayScene.from_seed(first_seed + i // views_per_batch, i % views_per_batch) for i in range(frames)]
    render_views(scenes[:1], size, size)  # warm-up
    t0 = time.perf_counter()
    for i in range(0, frames, views_per_batch):
        render_views(scenes[i:i + views_per_batch], size, size)
    return frames / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=24, help="frames per measurement (default: 24)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, "
          f"torch {torch.__version__}")
    print("| resolution | one view per call [frames/s] | 4 views of a scene per call [frames/s] |")
    print("| --- | --- | --- |")
    for size in (128, 256):
        print(f"| {size}x{size} | {_fps(size, args.frames, 1):.1f} | {_fps(size, args.frames, 4):.1f} |")
    with tempfile.TemporaryDirectory() as tmp:
        n_scenes, views = 10, 4
        generate_dataset(Path(tmp) / "d", n_scenes, views, 0, (128, 128))
        size = sum(p.stat().st_size for p in (Path(tmp) / "d").rglob("*.npz"))
        print(f"dataset size at 128x128: {size / (n_scenes * views) * 1000 / 2**20:.1f} MiB per 1000 frames")
    cmd = "python -m bench.render" + (f" --threads {args.threads}" if args.threads else "")
    print(f"reproduce: {cmd}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
