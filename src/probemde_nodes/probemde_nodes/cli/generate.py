"""`probemde generate`: render a training/validation/test dataset of simulated airway frames."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from probemde_core.camera import DEFAULT_FOV_DEG
from probemde_core.io_utils import write_json

from .common import (add_engine_choice, add_json_option, add_scene_options, field_of_view, positive_int, progress, resolution,
                     scene_specs, seed)


def register(sub) -> None:
    p = sub.add_parser(
        "generate", help="render a dataset of simulated RGB-D frames",
        description="Render N airway scenes x M camera views into DIR (one .npz per frame + manifest.json). "
                    "Scenes are split into train/val/test by the disjoint seed ranges of config/dataset.yaml. "
                    "Re-running the same command resumes an interrupted run.")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset directory (empty or resumable)")
    p.add_argument("--scenes", type=positive_int, required=True, metavar="N", help="number of airway scenes")
    p.add_argument("--views", type=positive_int, default=4, metavar="M", help="camera views per scene (default: 4)")
    p.add_argument("--seed", type=seed, default=0, metavar="S",
                   help="offset into each split's seed range (default: 0)")
    p.add_argument("--resolution", type=resolution, default=(64, 64), metavar="WxH",
                   help="frame size, e.g. 64 or 160x128 (default: 64, the cpu profile; the paper profile is 512)")
    add_scene_options(p, many_meshes=True)
    p.add_argument("--fov", type=field_of_view, default=DEFAULT_FOV_DEG,
                   help=f"horizontal field of view in degrees (default: {DEFAULT_FOV_DEG})")
    p.add_argument("--jobs", metavar="N", type=positive_int, default=None,
                   help="render N scenes at once, each in its own process (default: 1 with --engine local; one per "
                        "CPU of the cluster with --engine ray); the frames are the same")
    add_engine_choice(p)
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_core.data.datagen import generate_dataset      # torch and the compiled field: only when run

    t0 = time.perf_counter()

    def track(it, total):
        return progress(it, total=total, desc="scenes", unit="scene")

    m = generate_dataset(args.out, args.scenes, args.views, args.seed, args.resolution, args.fov, track,
                         scene_kind=scene_specs(args), engine=args.engine, workers=args.jobs, address=args.address)
    n = {s: len(v) for s, v in m["splits"].items()}
    dt = time.perf_counter() - t0
    print(f"dataset {args.out}: {n['train']} train, {n['val']} val, {n['test']} test frames at "
          f"{m['resolution'][0]}x{m['resolution'][1]} ({dt:.1f} s)")
    if args.json:
        write_json(args.json, {"out": str(args.out), "frames": n, "resolution": m["resolution"],
                               "scene_seeds": m["scene_seeds"], "seconds": dt})
    return 0
