"""Mesh airway throughput: RGB-D frames/s of the ray-cast mesh renderer (a ~200k-triangle branching airway and
the shipped sample) beside the procedural renderer at the same sizes, and the time of one signed_distance call
on 100 points (what the arm's contact model asks for).

    python -m bench.mesh_render [--frames N] [--threads T] [--pitch MM]
"""
from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.mesh_scene import MeshScene
from probemde_core.sim.sample_meshes import BRANCHING_MESH_PATH, branching_airway_mesh

SIZES = (128, 256)


def _fps(scenes: list, size: int) -> str:
    """Frames/s from the median frame time and, in brackets, from the fastest (robust to other load)."""
    scenes[0].render(size, size)                      # warm-up (ray-caster build, kernels)
    times = []
    for s in scenes:
        t0 = time.perf_counter()
        s.render(size, size)
        times.append(time.perf_counter() - t0)
    return f"{1 / statistics.median(times):.1f} ({1 / min(times):.1f})"


def _sd_ms(scene, n: int = 100, repeats: int = 300) -> float:
    """Median ms of signed_distance on n points spread over the view (camera_optical, within 40 mm)."""
    pts = np.random.default_rng(0).uniform([-0.01, -0.01, 0.0], [0.01, 0.01, 0.04], (n, 3))
    scene.signed_distance(pts)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        scene.signed_distance(pts)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=24, help="frames per measurement (default: 24)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--pitch", type=float, default=0.38, help="marching-cubes pitch of the large mesh, mm")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads")
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "branching_fine.ply"
        branching_airway_mesh(args.pitch).export(big)
        t0 = time.perf_counter()
        fine = [MeshScene.from_mesh(big, seed=i, view=i, frame="RAS") for i in range(args.frames)]
        setup = time.perf_counter() - t0
        n_big = len(fine[0].airway_mesh.mesh.faces)
        small = [MeshScene.from_seed(i, i) for i in range(args.frames)]
        n_small = len(small[0].airway_mesh.mesh.faces)
        procedural = [AirwayScene.from_seed(200000 + i) for i in range(args.frames)]
        print(f"large mesh: {n_big} triangles; load, centreline and {args.frames} camera placements "
              f"{setup:.1f} s")
        print("frames/s from the median frame time (from the fastest frame)")
        print(f"| resolution | mesh, {n_big // 1000}k triangles [frames/s] | mesh, {n_small // 1000}k triangles "
              f"[frames/s] | procedural [frames/s] |")
        print("| --- | --- | --- | --- |")
        for size in SIZES:
            print(f"| {size}x{size} | {_fps(fine, size)} | {_fps(small, size)} | {_fps(procedural, size)} |")
        print(f"signed_distance of 100 points: mesh ({n_big // 1000}k) {_sd_ms(fine[0]):.3f} ms, mesh "
              f"({n_small // 1000}k) {_sd_ms(small[0]):.3f} ms, procedural {_sd_ms(procedural[0]):.3f} ms")
    cmd = "python -m bench.mesh_render" + (f" --threads {args.threads}" if args.threads else "") \
        + (f" --frames {args.frames}" if args.frames != 24 else "")
    print(f"reproduce: {cmd}   (sample mesh: {BRANCHING_MESH_PATH.name})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
