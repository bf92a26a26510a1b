"""Rendering throughput (RGB-D frames/s) and dataset size per 1000 frames; with ``--against REV``, the same
measurement of the renderer at git revision REV in the same run (alternating processes), and the ratios.

    python -m bench.render [--frames N] [--threads T] [--against REV] [--rounds R]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from probemde_core.data.datagen import generate_dataset
from probemde_core.sim.airway_render import render_views
from probemde_core.sim.airway import AirwayScene

ROOT = Path(__file__).resolve().parents[1]
SIZES = (128, 256)
MODES = ((1, "one view per call"), (4, "4 views of a scene per call"))


def _fps(size: int, frames: int, views_per_batch: int, first_seed: int = 200000) -> float:
    scenes = [AirwayScene.from_seed(first_seed + i // views_per_batch, i % views_per_batch) for i in range(frames)]
    render_views(scenes[:1], size, size)  # warm-up
    t0 = time.perf_counter()
    for i in range(0, frames, views_per_batch):
        render_views(scenes[i:i + views_per_batch], size, size)
    return frames / (time.perf_counter() - t0)


def _measure(frames: int) -> dict[str, float]:
    return {f"{size}/{views}": _fps(size, frames, views) for size in SIZES for views, _ in MODES}


def _measure_at(source: Path | None, frames: int, threads: int | None) -> dict[str, float]:
    """_measure in a fresh process, with probemde_core from ``source`` (a checkout) or this one."""
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source / "src" / "probemde_core"), str(ROOT)])
    cmd = [sys.executable, "-m", "bench.render", "--measure-json", "--frames", str(frames)]
    if threads:
        cmd += ["--threads", str(threads)]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _against(rev: str, frames: int, threads: int | None, rounds: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "baseline"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), rev], cwd=ROOT, check=True,
                       capture_output=True)
        try:
            runs: dict[str, list[dict[str, float]]] = {"now": [], "baseline": []}
            for _ in range(rounds):                              # alternate, so drifting load hits both
                runs["now"].append(_measure_at(None, frames, threads))
                runs["baseline"].append(_measure_at(tree, frames, threads))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
    print(f"\nagainst {rev} (median of {rounds} alternating rounds of {frames} frames each):")
    print("| resolution | mode | this checkout [frames/s] | baseline [frames/s] | ratio |")
    print("| --- | --- | --- | --- | --- |")
    for size in SIZES:
        for views, label in MODES:
            key = f"{size}/{views}"
            now = statistics.median(r[key] for r in runs["now"])
            base = statistics.median(r[key] for r in runs["baseline"])
            print(f"| {size}x{size} | {label} | {now:.1f} | {base:.1f} | {now / base:.1f}x |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=24, help="frames per measurement (default: 24)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--against", metavar="REV", default=None,
                    help="also measure the renderer of git revision REV (a temporary worktree) in this run")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds with --against (default: 3)")
    ap.add_argument("--measure-json", action="store_true", help=argparse.SUPPRESS)   # the child of --against
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.measure_json:
        print(json.dumps(_measure(args.frames)))
        return 0
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, "
          f"torch {torch.__version__}")
    fps = _measure(args.frames)
    print("| resolution | one view per call [frames/s] | 4 views of a scene per call [frames/s] |")
    print("| --- | --- | --- |")
    for size in SIZES:
        print(f"| {size}x{size} | {fps[f'{size}/1']:.1f} | {fps[f'{size}/4']:.1f} |")
    with tempfile.TemporaryDirectory() as tmp:
        n_scenes, views = 10, 4
        generate_dataset(Path(tmp) / "d", n_scenes, views, 0, (128, 128))
        size = sum(p.stat().st_size for p in (Path(tmp) / "d").rglob("*.npz"))
        print(f"dataset size at 128x128: {size / (n_scenes * views) * 1000 / 2**20:.1f} MiB per 1000 frames")
    if args.against:
        _against(args.against, args.frames, args.threads, args.rounds)
    cmd = "python -m bench.render" + (f" --threads {args.threads}" if args.threads else "") \
        + (f" --against {args.against} --rounds {args.rounds}" if args.against else "")
    print(f"reproduce: {cmd}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
