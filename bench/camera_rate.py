"""The simulated camera's rate: frames/s of a camera moving along the lumen (sim.camera_stream.MovingCamera), today's
renderer (the scene's own sphere tracer) against the new one (the scene's surface mesh, rasterised and shaded by
sim.stream_render), one frame after another along the path, measured side by side in one run (alternating rounds)
at 256x256 and 640x480 on a few scenes; the depth, tissue and noise-free RGB of the new frames against the
tracer's at the same poses; with --node, frames/s received over DDS from the scene publisher node (its moving
camera renders ahead in a thread while it publishes), for both renderers.

    python -m bench.camera_rate [--scenes N] [--frames N] [--rounds R] [--speed M_S] [--rate HZ] [--first-seed S]
    python -m bench.camera_rate --node [--node-rate HZ] [--node-frames N] [--node-seconds S]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import maximum_filter, minimum_filter

from probemde_core.sim.camera_stream import MovingCamera
from probemde_core.sim.scene import make_scene, scene_from_dict
from probemde_core.sim.stream_render import SURFACE_PITCH_MM, stream_surface

SIZES = ((256, 256), (640, 480))
#: a pixel lies on a depth edge where the tracer's depths in its 3x3 neighbourhood span more than this [mm]
EDGE_MM = 1.0
METHODS = ("trace", "mesh")
LABELS = {"trace": "today: sphere tracer", "mesh": "new: surface mesh"}


def _times(frames: int, rate_hz: float) -> list[float]:
    """The frame times [s] of a camera at ``rate_hz``: the poses a stream of ``frames`` frames shows."""
    return [k / rate_hz for k in range(frames)]


def _run_method(method: str, cams: dict, times: list[float]) -> tuple[float, float, list]:
    """(wall seconds, CPU seconds of this process's threads, frames) of one renderer rendering ``times``."""
    t0, c0 = time.perf_counter(), time.process_time()
    frames = [cams[method].frame_at(t) for t in times]
    return time.perf_counter() - t0, time.process_time() - c0, frames


def _depth_stats(pairs: list[tuple]) -> dict[str, float]:
    """Valid-pixel and tissue agreement, |depth difference| median / p99 / p99.9 / max [mm] of (tracer, mesh)
    frame pairs where both are valid; the p99 and max off the tracer's depth edges (pixels whose 3x3 neighbourhood
    spans at most EDGE_MM), and the share of differences over 0.5 mm that lie on such an edge (a silhouette the
    two surfaces put a fraction of a pixel apart)."""
    agree, tissue, diffs, off_edge, large, large_on_edge = [], [], [], [], 0, 0
    for ref, got in pairs:
        a, b = np.isfinite(ref.depth), np.isfinite(got.depth)
        agree.append((a == b).mean())
        tissue.append((ref.tissue == got.tissue).mean())
        both = a & b
        diff = np.abs(ref.depth - got.depth).astype(np.float64) * 1e3
        filled = np.where(a, ref.depth, 1.0).astype(np.float64) * 1e3
        edge = maximum_filter(filled, 3) - minimum_filter(filled, 3) > EDGE_MM
        diffs.append(diff[both])
        off_edge.append(diff[both & ~edge])
        large += int((diff[both] > 0.5).sum())
        large_on_edge += int((diff[both & edge] > 0.5).sum())
    d, o = np.concatenate(diffs), np.concatenate(off_edge)
    return {"valid_agree": float(np.mean(agree)), "tissue_agree": float(np.mean(tissue)),
            "median_mm": float(np.median(d)), "p99_mm": float(np.percentile(d, 99)),
            "p999_mm": float(np.percentile(d, 99.9)), "max_mm": float(d.max()),
            "off_edge_p99_mm": float(np.percentile(o, 99)), "off_edge_max_mm": float(o.max()),
            "large_on_edge": large_on_edge / large if large else 1.0}


def _rgb_stats(scenes: list, size: tuple[int, int], speed: float, times: list[float]) -> dict[str, float]:
    """|RGB difference| [grey levels] of noise-free frames (sensor_noise 0): mean, p99, share within 8 levels."""
    diffs = []
    for scene in scenes:
        quiet = scene_from_dict({**scene.to_dict(), "sensor_noise": 0.0})
        trace, mesh = (MovingCamera(quiet, *size, speed, r) for r in ("trace", "mesh"))
        for t in times:
            diffs.append(np.abs(trace.frame_at(t).rgb.astype(np.int16) - mesh.frame_at(t).rgb).ravel())
    d = np.concatenate(diffs)
    return {"mean": float(d.mean()), "p99": float(np.percentile(d, 99)), "within8": float((d <= 8).mean())}


def measure(seeds: list[int], frames: int, rounds: int, speed: float, rate_hz: float, kind: str = "airway"
            ) -> dict:
    """Frames/s of each method at each size (total frames / total time over alternating rounds), the surface's
    build time per scene, and the accuracy of the mesh frames against the tracer's."""
    scenes = [make_scene(s, 0, kind=kind) for s in seeds]
    build = []
    for scene in scenes:
        t0 = time.perf_counter()
        stream_surface(scene)
        build.append(time.perf_counter() - t0)
    times = _times(frames, rate_hz)
    out: dict = {"build_s": build, "paths_mm": [], "sizes": {}}
    for size in SIZES:
        cams = []
        for scene in scenes:
            c = {r: MovingCamera(scene, *size, speed, r) for r in ("trace", "mesh")}
            for cam in c.values():
                cam.frame_at(0.0)                                  # warm-up: kernels, the surface's structures
            cams.append(c)
        if size == SIZES[0]:
            out["paths_mm"] = [c["mesh"].path.length_m * 1e3 for c in cams]
        spent, cpu = {m: 0.0 for m in METHODS}, {m: 0.0 for m in METHODS}
        pairs = []
        for r in range(rounds):                                    # alternate, so drifting load hits every method
            for c in cams:
                got = {}
                for m in METHODS:
                    seconds, cpu_s, got[m] = _run_method(m, c, times)
                    spent[m] += seconds
                    cpu[m] += cpu_s
                if r == 0:
                    pairs += list(zip(got["trace"], got["mesh"]))
        n = rounds * len(scenes) * frames
        out["sizes"][size] = {"fps": {m: n / spent[m] for m in METHODS},
                              "cpu_ms": {m: 1e3 * cpu[m] / n for m in METHODS}, "depth": _depth_stats(pairs),
                              "rgb": _rgb_stats(scenes, size, speed, times[:: max(1, frames // 3)])}
    return out


def _node_rate(size: tuple[int, int], renderer: str, rate_hz: float, speed: float, n_frames: int,
               seconds: float, seed: int, log_dir: Path) -> dict:
    """Frames/s the scene publisher's moving camera delivers over DDS: from the first image received, until
    ``n_frames`` arrived or ``seconds`` passed (the node's start and surface build not counted)."""
    import rclpy
    from sensor_msgs.msg import Image

    from probemde_core.wire.contract import TOPICS
    from probemde_nodes.conversions import stamp_ns
    from probemde_nodes.node_util import topic_qos

    w, h = size
    cmd = [sys.executable, "-m", "probemde_nodes.nodes.scene_publisher", "--ros-args"]
    for p in (f"seed:={seed}", f"width:={w}", f"height:={h}", f"rate_hz:={rate_hz}", f"camera_speed_m_s:={speed}",
              f"camera_renderer:={renderer}"):
        cmd += ["-p", p]
    log = log_dir / f"scene_publisher_{renderer}_{w}x{h}.log"
    proc = subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT)
    node = rclpy.create_node(f"camera_rate_{renderer}_{w}")
    got: list[tuple[float, int, int]] = []                     # (receive time, stamp, a checksum of the image)
    node.create_subscription(Image, TOPICS["image"], lambda m: got.append(
        (time.monotonic(), stamp_ns(m.header.stamp), hash(bytes(m.data[::97])))), topic_qos(TOPICS["image"]))
    try:
        deadline = time.monotonic() + 180.0
        while not got and time.monotonic() < deadline:          # the node's start, scene and surface
            if proc.poll() is not None:
                raise RuntimeError(f"scene_publisher exited ({proc.returncode}); its log: {log}")
            rclpy.spin_once(node, timeout_sec=0.01)
        if not got:
            raise RuntimeError(f"no image from scene_publisher within 180 s; its log: {log}")
        end = got[0][0] + seconds
        while len(got) < n_frames and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.005)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        node.destroy_node()
    span = got[-1][0] - got[0][0]
    return {"frames": len(got), "fps": (len(got) - 1) / span if span > 0 else float("nan"),
            "distinct_images": len({g[2] for g in got}), "distinct_stamps": len({g[1] for g in got})}


def measure_node(rate_hz: float, speed: float, n_frames: int, seconds: float, seed: int) -> dict:
    """_node_rate for both renderers at both sizes, in a ROS domain of this process's own."""
    os.environ["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy

    rclpy.init()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            return {(size, r): _node_rate(size, r, rate_hz, speed, n_frames, seconds, seed, Path(tmp))
                    for size in SIZES for r in ("mesh", "trace")}
    finally:
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=3, help="airway scenes, seeds from --first-seed (default: 3)")
    ap.add_argument("--first-seed", type=int, default=100000, help="first scene seed (default: 100000, validation)")
    ap.add_argument("--frames", type=int, default=10, help="frames per scene, method and round (default: 10)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds (default: 2)")
    ap.add_argument("--speed", type=float, default=0.01, help="camera speed along the lumen [m/s] (default: 0.01)")
    ap.add_argument("--rate", type=float, default=30.0, help="the camera's frame rate [Hz]: frame k shows the pose "
                    "at k / rate (default: 30)")
    ap.add_argument("--node", action="store_true", help="also measure the scene publisher node over DDS")
    ap.add_argument("--node-rate", type=float, default=30.0, help="the node's rate_hz (default: 30)")
    ap.add_argument("--node-frames", type=int, default=90, help="frames to receive per node run (default: 90)")
    ap.add_argument("--node-seconds", type=float, default=20.0, help="longest window per node run [s] (default: 20)")
    args = ap.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.scenes))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"{torch.get_num_threads()} torch threads; scenes {seeds[0]}..{seeds[-1]}, {args.frames} frames each at "
          f"{args.rate:g} Hz poses, camera {args.speed * 1e3:g} mm/s, {args.rounds} alternating rounds")
    res = measure(seeds, args.frames, args.rounds, args.speed, args.rate)
    print(f"surface mesh (marching cubes at {SURFACE_PITCH_MM} mm) build per scene: "
          f"{', '.join(f'{b:.1f}' for b in res['build_s'])} s; view path lengths "
          f"{', '.join(f'{p:.1f}' for p in res['paths_mm'])} mm")
    print(f"\nrenders of the moving camera's frames, one after another; load average {os.getloadavg()[0]:.1f} at the "
          f"end (other jobs share the {os.cpu_count()} cores)")
    print("| resolution | " + " | ".join(f"{LABELS[m]} [frames/s]" for m in METHODS) + " | ratio | "
          + " | ".join(f"{LABELS[m].split(':')[0]}: CPU per frame [ms]" for m in METHODS) + " |")
    print("| --- | " + " | ".join("---" for _ in METHODS) + " | --- | " + " | ".join("---" for _ in METHODS) + " |")
    for (w, h), r in res["sizes"].items():
        fps, cpu = r["fps"], r["cpu_ms"]
        print(f"| {w}x{h} | " + " | ".join(f"{fps[m]:.1f}" for m in METHODS)
              + f" | {fps['mesh'] / fps['trace']:.1f}x | " + " | ".join(f"{cpu[m]:.0f}" for m in METHODS) + " |")
    print("\naccuracy of the new frames against the sphere tracer's (same poses; depth where both valid)")
    print("| resolution | valid pixels agree | depth diff median [mm] | p99 [mm] | p99.9 [mm] | max [mm] | off depth "
          "edges p99 / max [mm] | diffs > 0.5 mm on a depth edge | tissue agrees |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (w, h), r in res["sizes"].items():
        d = r["depth"]
        print(f"| {w}x{h} | {100 * d['valid_agree']:.2f} % | {d['median_mm']:.4f} | {d['p99_mm']:.3f} | "
              f"{d['p999_mm']:.2f} | {d['max_mm']:.1f} | {d['off_edge_p99_mm']:.3f} / {d['off_edge_max_mm']:.3f} | "
              f"{100 * d['large_on_edge']:.1f} % | {100 * d['tissue_agree']:.2f} % |")
    print("\nnoise-free RGB (sensor_noise 0) of the same poses, |difference| in grey levels")
    print("| resolution | mean | p99 | within 8 levels |")
    print("| --- | --- | --- | --- |")
    for (w, h), r in res["sizes"].items():
        c = r["rgb"]
        print(f"| {w}x{h} | {c['mean']:.2f} | {c['p99']:.0f} | {100 * c['within8']:.2f} % |")
    if args.node:
        nodes = measure_node(args.node_rate, args.speed, args.node_frames, args.node_seconds, seeds[0])
        print(f"\nthe scene publisher node over DDS (rate_hz {args.node_rate:g}, camera_speed_m_s {args.speed:g}, "
              f"seed {seeds[0]}): frames received per second from the first image")
        print("| resolution | camera_renderer | frames received | frames/s | distinct images | distinct stamps |")
        print("| --- | --- | --- | --- | --- | --- |")
        for ((w, h), r), v in nodes.items():
            print(f"| {w}x{h} | {r} | {v['frames']} | {v['fps']:.1f} | {v['distinct_images']} | "
                  f"{v['distinct_stamps']} |")
    defaults = {"scenes": 3, "first_seed": 100000, "frames": 10, "rounds": 2, "speed": 0.01, "rate": 30.0}
    cmd = "python -m bench.camera_rate" + "".join(
        f" --{k.replace('_', '-')} {getattr(args, k):g}" for k, v in defaults.items() if getattr(args, k) != v)
    if args.node:
        cmd += f" --node --node-rate {args.node_rate:g} --node-frames {args.node_frames} " \
               f"--node-seconds {args.node_seconds:g}"
    print(f"\nreproduce: {cmd}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
