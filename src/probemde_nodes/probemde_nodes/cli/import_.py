"""`probemde import`: turn a lab's own RGB-D pairs into a ProbeMDE dataset."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from probemde_core.io_utils import write_json

from .common import add_json_option, field_of_view, positive_float, progress, resolution


def _intrinsics(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy, got '{text}'") from None
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"expected four numbers fx,fy,cx,cy, got '{text}'")
    if not all(math.isfinite(v) for v in values) or values[0] <= 0 or values[1] <= 0:
        raise argparse.ArgumentTypeError(f"intrinsics must be finite with fx, fy > 0, got '{text}'")
    return values


def register(sub) -> None:
    p = sub.add_parser(
        "import", help="import your own RGB-D pairs as a dataset",
        description="Pair RGB images (PNG/JPEG) in --rgb with depth maps of the same file stem in --depth "
                    "(.npy in metres, 16-bit PNG in millimetres, or .exr in metres) and write a ProbeMDE dataset "
                    "to --out. Frames are split in file order into contiguous train/val/test blocks. Zero, "
                    "negative and non-finite depths are stored as NaN (invalid, REP 118; negative ones with a "
                    "warning); a depth beyond 10 m (a unit mistake) or a map without one valid pixel is refused.")
    p.add_argument("--rgb", type=Path, required=True, metavar="DIR", help="directory of RGB images")
    p.add_argument("--depth", type=Path, required=True, metavar="DIR", help="directory of depth maps")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset directory to write")
    cam = p.add_mutually_exclusive_group(required=True)
    cam.add_argument("--intrinsics", type=_intrinsics, metavar="FX,FY,CX,CY",
                     help="pinhole intrinsics of the source images, in pixels")
    cam.add_argument("--fov", type=field_of_view, metavar="DEG", help="horizontal field of view instead")
    p.add_argument("--resolution", type=resolution, default=None, metavar="WxH",
                   help="resize frames to this size (default: keep the source size)")
    p.add_argument("--png-depth-scale", type=positive_float, default=1e-3, metavar="M",
                   help="metres per unit of 16-bit PNG depth (default: 0.001, i.e. millimetres)")
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_core.data.datagen import import_rgbd          # torch and the compiled field: only when run

    def track(it, total):
        return progress(it, total=total, desc="importing", unit="frame")

    m = import_rgbd(args.rgb, args.depth, args.out, args.intrinsics, args.fov, args.resolution,
                    args.png_depth_scale, track, warn=lambda line: print(f"warning: {line}", file=sys.stderr))
    n = {s: len(v) for s, v in m["splits"].items()}
    print(f"dataset {args.out}: {n['train']} train, {n['val']} val, {n['test']} test frames at "
          f"{m['resolution'][0]}x{m['resolution'][1]}")
    if args.json:
        write_json(args.json, {"out": str(args.out), "frames": n, "resolution": m["resolution"]})
    return 0
