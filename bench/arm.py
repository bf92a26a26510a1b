"""Accuracy, reach and speed of the simulated concentric-tube arm on held-out scenes, and its figure.

    python -m bench.arm [--scenes N] [--probes P] [--resolution R] [--split test|val] [--no-body] [--figure PNG]
                        [--json OUT]

Over random reachable pixels (reachability mask from the ground-truth depth) of the first N scenes of the split
(config/dataset.yaml; test by default), the tube-body check in force against the rendered depth unless --no-body:
measured-depth error vs ground truth at the re-projected pixel (bias, std,
95th percentile of |error|, mm), how often a mask-reachable probe makes contact, the fraction of the image
the arm can reach, the mean simulated duration of one probe and the compute time per probe. The figure
shows one probe: the arm inside the airway tracing a ray to contact, the image, and the sensor signal.
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import torch

from probemde_core.arm.body import NO_BODY_CHECK, DepthMapTissue
from probemde_core.arm.arm_config import load_arm_config
from probemde_core.arm.probe import STATUSES, ProbeResult, SimulatedArm, probe
from probemde_core.arm.workspace import reachability_mask
from probemde_core.config import config_dir, split_seed_ranges
from probemde_core.io_utils import write_json
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_core.evaluation.viz import _plt, save_figure


def run(scenes: int, probes: int, resolution: int, seed: int = 0, split: str = "test", body: bool = True):
    """Probe ``probes`` random mask-reachable pixels on each of ``scenes`` scenes of ``split``; per-probe records."""
    cfg = load_arm_config()
    first = split_seed_ranges()[split][0]
    rng = np.random.default_rng(seed)
    records, reach, example = [], [], None
    for k in range(scenes):
        scene = AirwayScene.from_seed(first + k)
        frame = render_frame(scene, resolution, resolution)
        mask = reachability_mask(frame.camera, frame.depth, cfg, body=body)
        # --no-body: the study of the tip alone, as before the tube-body check existed
        tissue = DepthMapTissue(frame.camera, frame.depth) if body else NO_BODY_CHECK
        reach.append(float(mask.mean()))
        v, u = np.nonzero(mask)
        if len(u) == 0:
            continue
        arm = SimulatedArm(cfg, np.random.default_rng([seed, first + k]))
        for i in rng.choice(len(u), size=min(probes, len(u)), replace=False):
            r = probe(scene, frame.camera, (u[i], v[i]), arm=arm, tissue=tissue, transit="channel")
            records.append(r)
            if (example is None and r.status == "contact" and 0.015 < r.depth_m < 0.03
                    and abs(r.error_m) < 0.001 and not r.reason):
                example = (scene, frame, mask, r, arm)
        print(f"scene {first + k}: reachable {100 * mask.mean():.1f}% of the image, "
              f"{sum(r.status == 'contact' for r in records)} contacts so far", flush=True)
    return cfg, records, reach, example


def time_shares(records: list[ProbeResult], on_ray_m: float = 3e-4) -> dict:
    """Share of the simulated probing time spent on the tare, turning the retracted tubes, extending them onto the
    ray, tracing the ray and retracting (what travel ordering can save is the turning alone)."""
    tot = dict.fromkeys(("tare", "turn", "extend", "trace", "retract"), 0.0)
    for r in records:
        if not len(r.time_s):
            continue
        a, t = r.actuators, r.time_s
        dt = np.diff(np.r_[t[0] - (t[1] - t[0] if len(t) > 1 else 0.0), t])
        ext = np.r_[False, np.abs(np.diff(a[:, [1, 3]], axis=0)).sum(1) > 0]
        rot = np.r_[False, np.abs(np.diff(a[:, [0, 2]], axis=0)).sum(1) > 0]
        along = r.commanded_tip_m @ r.ray_m
        on_ray = np.linalg.norm(r.commanded_tip_m - along[:, None] * r.ray_m, axis=1) < on_ray_m
        first = int(np.argmax(on_ray)) if on_ray.any() else len(a)
        tot["tare"] += float(t[0] - dt[0])
        tot["turn"] += float(dt[:first][rot[:first] & ~ext[:first]].sum())
        tot["extend"] += float(dt[:first][ext[:first]].sum())
        tot["trace"] += float(dt[first:].sum())
        tot["retract"] += float(r.duration_s - t[-1])
    total = sum(tot.values())
    return {k: v / total for k, v in tot.items()} if total > 0 else tot


def summarise(records: list[ProbeResult], reach: list[float]) -> dict:
    err = np.array([r.error_m for r in records if r.status == "contact" and np.isfinite(r.error_m)]) * 1e3
    comp = np.array([r.compute_s for r in records])
    dur = np.array([r.duration_s for r in records])
    body = np.array([r.max_body_penetration_m for r in records]) * 1e3
    limit_mm = load_arm_config().safety.max_body_penetration_m * 1e3
    return {
        "probes": len(records),
        "status": {s: int(sum(r.status == s for r in records)) for s in STATUSES},
        "error_mm": {"bias": float(err.mean()), "std": float(err.std()),
                     "p95_abs": float(np.percentile(np.abs(err), 95)), "max_abs": float(np.abs(err).max())},
        "reachable_fraction": {"mean": float(np.mean(reach)), "min": float(np.min(reach)),
                               "max": float(np.max(reach))},
        "simulated_duration_s": {"mean": float(dur.mean()), "median": float(np.median(dur))},
        "compute_s_per_probe": {"mean": float(comp.mean()), "median": float(np.median(comp)),
                                "max": float(comp.max())},
        "max_penetration_mm": float(max(r.max_penetration_m for r in records) * 1e3),
        "body_penetration_mm": {"max": float(body.max()), "p95": float(np.percentile(body, 95)),
                                "share_over_limit": float((body > limit_mm).mean())},
        "body_stops": int(sum("tube body" in r.reason for r in records)),
        "time_shares": time_shares(records),
    }


def figure(example, cfg, path: Path) -> None:
    """Side view and 3-D view of the arm tracing a ray to contact, the image, and the signal."""
    scene, frame, mask, r, arm = example
    plt = _plt()
    c = r.measured_uv
    a_end = r.actuators[-1]
    bb = arm.true_backbone(a_end)[0] * 1e3
    names = arm.kin.backbone_names
    split = names.index("outer_tip") + 1
    ray_end = r.ray_m * (r.depth_m / r.ray_m[2] + 0.004) * 1e3
    contact = r.sensed_point_m * 1e3
    # airway wall: SDF samples near the surface, in the slab around the plane of the ray and the arm
    g = np.random.default_rng(0)
    pts = g.uniform([-14, -14, 0.5], [14, 14, max(40.0, contact[2] + 12)], size=(300_000, 3)) * 1e-3
    sd = scene.signed_distance(pts)
    wall = pts[np.abs(sd) < 2.5e-4] * 1e3
    normal = np.cross(r.ray_m, [0.0, 1.0, 0.0] if abs(r.ray_m[1]) < 0.9 else [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    fig = plt.figure(figsize=(15, 5.2))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    near = np.abs((wall - contact) @ normal) < 6.0
    w = wall[near][g.permutation(int(near.sum()))[:6000]]
    ax.scatter(w[:, 2], w[:, 0], -w[:, 1], s=0.6, c=w[:, 2], cmap="pink", alpha=0.35, depthshade=False)
    cam = frame.camera
    corners = np.array([[0, 0], [cam.width - 1, 0], [cam.width - 1, cam.height - 1], [0, cam.height - 1]])
    fr = cam.rays(corners) * 8.0
    for k in range(4):
        q = np.stack([np.zeros(3), fr[k], fr[(k + 1) % 4]])
        ax.plot(q[:, 2], q[:, 0], -q[:, 1], color="0.3", lw=0.8)
    ax.plot([0, ray_end[2]], [0, ray_end[0]], [0, -ray_end[1]], "--", color="tab:blue", lw=1.2, label="pixel ray")
    ax.plot(bb[:split, 2], bb[:split, 0], -bb[:split, 1], color="tab:gray", lw=3.5, label="outer tube")
    ax.plot(bb[split - 1:, 2], bb[split - 1:, 0], -bb[split - 1:, 1], color="tab:orange", lw=2.2,
            label="inner tube + probe wire")
    tp = r.tip_path_m * 1e3
    ax.plot(tp[:, 2], tp[:, 0], -tp[:, 1], color="tab:green", lw=0.8, label="tip path")
    ax.scatter([contact[2]], [contact[0]], [-contact[1]], color="red", s=40, marker="*", label="sensed contact")
    ax.set_xlabel("z (depth) [mm]")
    ax.set_ylabel("x [mm]")
    ax.set_zlabel("-y [mm]")
    ax.view_init(elev=18, azim=-62)
    ax.locator_params(nbins=5)
    ax.set_box_aspect((2.0, 1.0, 1.0))
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title("arm in the airway (camera_optical)")
    ax2 = fig.add_subplot(1, 3, 2)
    ax2.imshow(frame.rgb)
    ax2.contour(mask, [0.5], colors="cyan", linewidths=0.8)
    ax2.plot(*r.pixel, "o", mfc="none", mec="yellow", ms=10, label="requested pixel")
    ax2.plot(*c, "r+", ms=10, label="re-projected contact")
    uv_path, _ = cam.project(r.tip_path_m)
    ax2.plot(uv_path[:, 0], uv_path[:, 1], color="tab:green", lw=0.8, label="tip path (projected)")
    ax2.set_xlim(0, cam.width - 1)
    ax2.set_ylim(cam.height - 1, 0)
    ax2.legend(loc="lower left", fontsize=7)
    ax2.set_title(f"reachable region (cyan); depth {r.depth_m * 1e3:.1f} mm, gt {r.gt_depth_m * 1e3:.1f} mm")
    ax3 = fig.add_subplot(1, 3, 3)
    t = r.time_s
    sel = t > t[-1] - 1.5
    ax3.plot(t[sel], r.signal_pf[sel], lw=0.8, label="capacitance")
    ax3.axhline(r.tare_pf + cfg.sensor.threshold_pf, color="tab:red", ls="--", lw=0.8, label="tare + threshold")
    ax3.set_xlabel("time [s]")
    ax3.set_ylabel("signal [pF]")
    ax4 = ax3.twinx()
    ax4.plot(t[sel], -scene.signed_distance(r.tip_path_m[sel]) * 1e3, color="tab:green", lw=0.8,
             label="penetration")
    ax4.set_ylabel("tip penetration into tissue [mm]")
    ax3.legend(loc="upper left", fontsize=7)
    ax4.legend(loc="center left", fontsize=7)
    ax3.set_title(f"contact confirmed at {t[-1]:.1f} s ({r.duration_s:.1f} s with the retraction)")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=12, help="scenes of the split (default: 12)")
    ap.add_argument("--split", choices=("test", "val"), default="test", help="which scenes (default: test)")
    ap.add_argument("--no-body", action="store_true", help="without the tube-body check (as before it existed)")
    ap.add_argument("--probes", type=int, default=25, help="random reachable pixels per scene (default: 25)")
    ap.add_argument("--resolution", type=int, default=128, help="square image size (default: 128)")
    ap.add_argument("--seed", type=int, default=0, help="seed of pixel choice, arm errors and noise (default: 0)")
    ap.add_argument("--figure", type=Path, default=config_dir().parent / "docs" / "figures" / "arm_probe.png",
                    help="figure path (default: docs/figures/arm_probe.png)")
    ap.add_argument("--json", type=Path, default=None, help="also write the summary as JSON")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cfg, records, reach, example = run(args.scenes, args.probes, args.resolution, args.seed, args.split,
                                       not args.no_body)
    s = summarise(records, reach)
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}; "
          f"{s['probes']} probes on {args.scenes} {args.split} scenes at {args.resolution}x{args.resolution}, "
          f"{time.perf_counter() - t0:.0f} s")
    e = s["error_mm"]
    print("| metric | value |\n| --- | --- |")
    print(f"| probes (status counts) | {s['probes']} ({', '.join(f'{k} {v}' for k, v in s['status'].items())}) |")
    print(f"| depth error bias / std / p95 abs / max abs [mm] | {e['bias']:.2f} / {e['std']:.2f} / "
          f"{e['p95_abs']:.2f} / {e['max_abs']:.2f} |")
    rf = s["reachable_fraction"]
    print(f"| reachable fraction of the image (mean, min-max) | {100 * rf['mean']:.1f}% "
          f"({100 * rf['min']:.1f}-{100 * rf['max']:.1f}%) |")
    print(f"| simulated duration per probe (mean / median) [s] | {s['simulated_duration_s']['mean']:.1f} / "
          f"{s['simulated_duration_s']['median']:.1f} |")
    cs = s["compute_s_per_probe"]
    print(f"| compute per probe (mean / median / max) [s] | {cs['mean']:.3f} / {cs['median']:.3f} / {cs['max']:.3f} |")
    print(f"| deepest penetration [mm] (limit {cfg.safety.max_penetration_m * 1e3:.2f}) | "
          f"{s['max_penetration_mm']:.3f} |")
    b = s["body_penetration_mm"]
    print(f"| tube-body press into tissue, max / p95 [mm] (limit {cfg.safety.max_body_penetration_m * 1e3:.2f}) | "
          f"{b['max']:.3f} / {b['p95']:.3f} ({100 * b['share_over_limit']:.1f}% of probes over) |")
    print(f"| probes stopped by the body check | {s['body_stops']} |")
    print("| share of probing time: " + ", ".join(s["time_shares"]) + " | "
          + " / ".join(f"{100 * v:.1f}%" for v in s["time_shares"].values()) + " |")
    if example is not None:
        figure(example, cfg, args.figure)
        print(f"figure: {args.figure}")
    if args.json:
        write_json(args.json, {"config": vars(args) | {"figure": str(args.figure), "json": str(args.json)}, **s})
    print(f"reproduce: python -m bench.arm --scenes {args.scenes} --probes {args.probes} "
          f"--resolution {args.resolution} --seed {args.seed} --split {args.split}"
          + (" --no-body" if args.no_body else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
