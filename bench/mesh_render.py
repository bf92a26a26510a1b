"""Mesh airway throughput: RGB-D frames/s of the ray-cast mesh renderer (a ~200k-triangle branching airway and
the shipped sample) beside the procedural renderer at the same sizes, and the time of one signed_distance call
on 100 points (what the arm's contact model asks for); then the cross-check of the two renderers and of the arm
on them: procedural airways sphere-traced and their own marching-cubes surfaces (0.3 mm) ray-cast from the same
camera, and a perfect arm (no model or encoder errors) probing the same pixels of both.

    python -m bench.mesh_render [--frames N] [--threads T] [--pitch MM] [--crosscheck SEEDS]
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


def crosscheck(seed: int, tmp: Path, size: int = 128, probes: int = 4) -> dict:
    """One procedural airway against its marching-cubes mesh: valid-pixel agreement, |depth difference| (median,
    95th percentile, m) where both are valid, tissue agreement, and |contact depth difference| of a perfect arm."""
    from probemde_core.arm.arm_config import load_arm_config
    from probemde_core.arm.probe import SimulatedArm, probe
    from probemde_core.arm.body import NO_BODY_CHECK
    from probemde_core.arm.workspace import reachability_mask
    from probemde_core.sim.sample_meshes import procedural_airway_mesh

    airway = AirwayScene.from_seed(seed)
    ref = airway.render(size, size)
    cam, pose = ref.camera, airway.camera_to_world_mm
    v, u = np.nonzero(np.isfinite(ref.depth))
    seen = cam.back_project(np.column_stack([u, v]).astype(float), ref.depth[v, u].astype(float)) * 1e3
    seen = np.vstack([seen @ pose[:3, :3].T + pose[:3, 3], pose[:3, 3]])
    path = tmp / f"procedural_{seed}.ply"
    procedural_airway_mesh(seed, 0.3, (seen.min(0) - 1.5, seen.max(0) + 1.5)).export(path)
    camera_pose = pose.copy()
    camera_pose[:3, 3] *= 1e-3
    mesh = MeshScene.from_dict({**MeshScene.from_mesh(path, seed=seed, frame="RAS").to_dict(),
                                "camera_pose": camera_pose.tolist(), "fov_deg": airway.params["fov_deg"]})
    got = mesh.render(size, size)
    a, b = np.isfinite(ref.depth), np.isfinite(got.depth)
    diff = np.abs(ref.depth[a & b] - got.depth[a & b])
    cfg = load_arm_config().replace(**{"model_error.curvature_rel_std": 0.0, "model_error.base_offset_std_m": 0.0,
                                       "model_error.base_rotation_std_deg": 0.0, "encoder.rotation_std_rad": 0.0,
                                       "encoder.translation_std_m": 0.0, "sensor.noise_std_pf": 0.0})
    rv, ru = np.nonzero(reachability_mask(ref.camera, ref.depth, (cfg,)))
    pick = np.random.default_rng(seed).choice(len(ru), size=min(probes, len(ru)), replace=False)
    contact = []
    for i in pick:
        r = [probe(s, ref.camera, (float(ru[i]), float(rv[i])), arm=SimulatedArm(cfg, np.random.default_rng(0)),
                   tissue=NO_BODY_CHECK, transit="channel") for s in (airway, mesh)]
        if all(x.status == "contact" for x in r):
            contact.append(abs(r[0].depth_m - r[1].depth_m))
    return {"valid_agree": float((a == b).mean()), "median_m": float(np.median(diff)),
            "p95_m": float(np.percentile(diff, 95)), "tissue_agree": float((ref.tissue == got.tissue).mean()),
            "contacts": len(contact), "attempts": len(pick),
            "contact_max_m": float(max(contact)) if contact else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=24, help="frames per measurement (default: 24)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--pitch", type=float, default=0.38, help="marching-cubes pitch of the large mesh, mm")
    ap.add_argument("--crosscheck", default="100000:100005", metavar="A:B",
                    help="validation seeds of the renderer and arm cross-check (default 100000:100005; '' skips it)")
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
        if args.crosscheck:
            lo, hi = (int(x) for x in args.crosscheck.split(":"))
            print("\ncross-check at 128x128: procedural sphere trace against its marching-cubes mesh (0.3 mm)")
            print("| seed | valid pixels agree | median depth diff [mm] | 95th pct [mm] | tissue agrees | perfect-arm "
                  "contacts on both | max contact depth diff [mm] |")
            print("| --- | --- | --- | --- | --- | --- | --- |")
            for seed in range(lo, hi):
                c = crosscheck(seed, Path(tmp))
                print(f"| {seed} | {100 * c['valid_agree']:.2f} % | {1e3 * c['median_m']:.4f} | {1e3 * c['p95_m']:.4f} "
                      f"| {100 * c['tissue_agree']:.2f} % | {c['contacts']} of {c['attempts']} "
                      f"| {1e3 * c['contact_max_m']:.4f} |")
    cmd = "python -m bench.mesh_render" + (f" --threads {args.threads}" if args.threads else "") \
        + (f" --frames {args.frames}" if args.frames != 24 else "") \
        + (f" --crosscheck '{args.crosscheck}'" if args.crosscheck != "100000:100005" else "")
    print(f"reproduce: {cmd}   (sample mesh: {BRANCHING_MESH_PATH.name})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
