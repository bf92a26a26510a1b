"""`probemde probe`: touch pixels of a simulated scene with the simulated concentric-tube arm."""
from __future__ import annotations

import argparse
import math

import numpy as np

from probemde_core.arm.arm_config import ARM_SELECTIONS, arm_selection, load_arm_configs
from probemde_core.errors import ProbeMDEError
from probemde_core.io_utils import write_json

from .common import add_json_option, add_scene_options, progress, resolution, scene_spec, seed, view_index


def pixel(text: str) -> tuple[float, float]:
    """'u,v' -> (u, v) in pixels (column, row)."""
    try:
        u, v = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a pixel u,v (column,row), got '{text}'") from None
    if not (math.isfinite(u) and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"pixel coordinates must be finite, got '{text}'")
    return u, v


def register(sub) -> None:
    p = sub.add_parser(
        "probe", help="touch pixels with the simulated concentric-tube arm",
        description="Probe pixels of a simulated airway scene with the simulated Virtuoso concentric-tube arms "
                    "(right: config/arm.yaml, urdf/virtuoso_arm.urdf; left: config/arm_left.yaml, "
                    "urdf/virtuoso_arm_left.urdf): each pixel goes to an arm that reaches its ray, whose tip traces "
                    "the ray until the capacitance sensor feels tissue; the sensed point is re-projected to (u, v, "
                    "depth) and compared with the ground truth at that pixel. Probes run in the order given, one "
                    "at a time. A probe stops (safety_stop) before a tube's body would press deeper than "
                    "safety.max_body_penetration_m, less body_margin_m, into the surface the camera sees.")
    p.add_argument("--seed", type=seed, required=True, help="scene seed")
    p.add_argument("--view", type=view_index, default=0, help="camera view index within the scene (default: 0)")
    add_scene_options(p)
    p.add_argument("--pixels", type=pixel, nargs="+", required=True, metavar="U,V",
                   help="pixels to probe as column,row of the --resolution image, e.g. 64,80 70.5,40")
    p.add_argument("--resolution", type=resolution, default=(128, 128), metavar="WxH",
                   help="image size the pixels refer to, e.g. 128 or 160x128 (default: 128)")
    p.add_argument("--arms", choices=tuple(ARM_SELECTIONS), default="both",
                   help="which arm(s) may probe: right, left, or both (default: both; each pixel goes to an arm "
                        "that reaches it)")
    p.add_argument("--arm-seed", type=seed, default=0,
                   help="seed of the arm's model errors and sensor/encoder noise (default: 0)")
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_core.arm.policy import ProbePolicy
    from probemde_core.arm.touch import ArmTouch              # torch, the arm model, the renderer: only when run
    from probemde_core.sim.scene import render_frame
    from probemde_core.sim.scene import make_scene

    width, height = args.resolution
    scene = make_scene(args.seed, args.view, kind=scene_spec(args))
    camera = scene.camera(width, height)          # the intrinsics render_frame(scene, width, height) uses
    outside = [f"{u:g},{v:g}" for u, v in args.pixels if not camera.contains(np.array([[u, v]]))[0]]
    if outside:
        raise ProbeMDEError(f"pixel(s) {' '.join(outside)} outside the {width}x{height} image "
                            f"(u in [0, {width - 1}], v in [0, {height - 1}])")
    touch = ArmTouch(scene, camera, load_arm_configs(arm_selection(args.arms)),
                     np.random.default_rng([args.arm_seed, 0xA24]), policy=ProbePolicy(order="given"))
    touch.see(render_frame(scene, width, height).depth, None)   # the tube bodies are checked against the visible surface
    results = [touch.probe_pixel(px) for px in progress(args.pixels, desc="probing", unit="probe")]
    several = len(touch.arms) > 1
    for r in results:
        mm = lambda x: "    -   " if not math.isfinite(x) else f"{x * 1e3:8.2f}"  # noqa: E731
        where = "" if r.measured_uv is None else f" at ({r.measured_uv[0]:.1f}, {r.measured_uv[1]:.1f})"
        arm = f"{r.arm:<5} arm: " if several else ""
        print(f"pixel ({r.pixel[0]:g}, {r.pixel[1]:g}): {arm}{r.status:<11} depth {mm(r.depth_m)} mm{where}  "
              f"gt {mm(r.gt_depth_m)} mm  error {mm(r.error_m)} mm  {r.duration_s:5.1f} s"
              + (f"  ({r.reason})" if r.reason else ""))
    counts = {s: sum(r.status == s for r in results) for s in ("contact", "unreachable", "no_contact", "safety_stop")}
    print(", ".join(f"{n} {s}" for s, n in counts.items() if n))
    if args.json:
        write_json(args.json, {"probes": [r.to_json() for r in results]})
    return 0
