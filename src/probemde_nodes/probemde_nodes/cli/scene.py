"""`probemde scene`: render simulated airway scenes (procedural or views of a mesh) to RGB, depth (float +
colour-mapped) and a preview; for a mesh, also a picture of the camera path over it."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from probemde_core.errors import ProbeMDEError
from probemde_core.camera import DEFAULT_FOV_DEG
from probemde_core.io_utils import atomic_write, ensure_writable_dir, read_json, write_json

from .common import (add_json_option, add_scene_options, field_of_view, positive_int, progress, resolution, scene_spec,
                     seed, view_index)


def register(sub) -> None:
    p = sub.add_parser(
        "scene", help="render simulated airway scenes",
        description="Render airway scenes as the endoscope sees them: procedural airways (trachea, cartilage rings, "
                    "tumour surrogates, carina) or, with --mesh FILE, views along the lumen of your own airway "
                    "mesh (a CT segmentation as STL, OBJ or PLY). For each scene DIR/<seed>_<view>/ gets rgb.png, "
                    "depth.npy (float32 metres, NaN invalid), depth_mm.png (16-bit millimetres, 0 invalid), "
                    "depth_color.png and scene.json; DIR/preview.png shows all of them, and for a mesh "
                    "DIR/path.png the lumen's centreline and the cameras over the mesh.")
    p.add_argument("--seed", type=seed, default=200000, help="scene seed (default: 200000)")
    p.add_argument("--count", type=positive_int, default=1, help="render seeds SEED .. SEED+COUNT-1 (default: 1)")
    p.add_argument("--view", type=view_index, default=0, help="camera view index within the scene (default: 0)")
    p.add_argument("--views", type=positive_int, default=1, metavar="N",
                   help="render views VIEW .. VIEW+N-1 of each seed (default: 1; of a mesh: N camera places along "
                        "its lumen)")
    p.add_argument("--resolution", type=resolution, default=(256, 256), metavar="WxH",
                   help="image size, e.g. 256 or 320x256 (default: 256)")
    p.add_argument("--fov", type=field_of_view, default=DEFAULT_FOV_DEG,
                   help=f"horizontal field of view in degrees (default: {DEFAULT_FOV_DEG})")
    add_scene_options(p)
    p.add_argument("--from-json", type=Path, metavar="FILE", default=None,
                   help="render the scene described by FILE (a scene.json) instead of --seed")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_core.sim.scene import render_frame# torch and the compiled field: only when run
    from probemde_core.sim.scene import make_scene, scene_from_dict
    from probemde_core.evaluation.viz import colorize_depth, save_png, scene_preview

    out = ensure_writable_dir(args.out)
    if args.from_json is not None:
        scenes = [scene_from_dict(read_json(args.from_json, "scene description"))]
    else:
        spec = scene_spec(args)
        scenes = [make_scene(args.seed + i, args.view + v, kind=spec, fov_deg=args.fov)
                  for i in range(args.count) for v in range(args.views)]
    width, height = args.resolution
    frames, records = [], []
    for scene in progress(scenes, desc="rendering", unit="scene"):
        frame = render_frame(scene, width, height)
        tag = f"{scene.seed}_{scene.view}"
        d = out / tag
        d.mkdir(exist_ok=True)
        save_png(d / "rgb.png", frame.rgb)
        atomic_write(d / "depth.npy", lambda tmp, f=frame: np.save(open(tmp, "wb"), f.depth))
        mm = np.nan_to_num(frame.depth * 1e3, nan=0.0)
        save_png(d / "depth_mm.png", np.clip(np.rint(mm), 0, 65535).astype(np.uint16))
        save_png(d / "depth_color.png", colorize_depth(frame.depth))
        write_json(d / "scene.json", scene.to_dict())
        frames.append(frame)
        valid = np.isfinite(frame.depth)
        records.append({"seed": scene.seed, "view": scene.view, "dir": str(d),
                        "valid_fraction": float(valid.mean()),
                        "depth_min_m": float(np.nanmin(frame.depth)) if valid.any() else None,
                        "depth_max_m": float(np.nanmax(frame.depth)) if valid.any() else None})
    if not frames:
        raise ProbeMDEError("nothing to render")
    scene_preview(frames, [f"seed {r['seed']} view {r['view']}" for r in records], out / "preview.png")
    for r in records:
        lo, hi = (r["depth_min_m"] or float("nan")) * 1e3, (r["depth_max_m"] or float("nan")) * 1e3
        print(f"seed {r['seed']} view {r['view']}: depth {lo:.1f}-{hi:.1f} mm, "
              f"{100 * r['valid_fraction']:.1f}% valid -> {r['dir']}")
    print(f"preview: {out / 'preview.png'}")
    meshes = [s for s in scenes if getattr(s, "kind", None) == "mesh"]
    if meshes:
        from probemde_core.evaluation.viz import mesh_path_figure
        mesh_path_figure(meshes, out / "path.png")
        print(f"camera path: {out / 'path.png'}")
    if args.json:
        write_json(args.json, {"scenes": records, "preview": str(out / "preview.png")})
    return 0
