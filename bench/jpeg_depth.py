"""How much a JPEG camera moves the ensemble's depth: zero-touch predictions from the raw image and from its JPEG
round trip (OpenCV, as probemde_core.camera_calibration encodes and decodes a CompressedImage), on held-out scenes.

    python -m bench.jpeg_depth [--weights default] [--seeds 200000:200010] [--quality 90]

Prints per scene and on average the depth difference (AbsRel of JPEG against raw depth, largest pixel difference)
and each one's AbsRel against ground truth; PNG is lossless, so its depth is the raw one's.
"""
from __future__ import annotations

import argparse
import datetime
import platform

import numpy as np

from probemde_core.camera_calibration import decode_compressed, encode_compressed
from probemde_core.metrics import depth_metrics
from probemde_core.model.ensemble import Ensemble, ensemble_resolution
from probemde_core.sim.scene import make_scene, render_frame


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=None, help="shipped ensemble or weights folder (default: the default)")
    ap.add_argument("--seeds", default="200000:200010", help="scenes A:B (default test scenes 200000:200010)")
    ap.add_argument("--quality", type=int, default=90, help="JPEG quality (default 90)")
    args = ap.parse_args(argv)
    a, b = (int(x) for x in args.seeds.split(":"))
    ensemble = Ensemble.load(args.weights)
    width, height = ensemble_resolution(args.weights)
    rows = []
    for seed in range(a, b):
        frame = render_frame(make_scene(seed, 0), width, height)
        jpeg = decode_compressed(encode_compressed(frame.rgb, "jpeg", args.quality)[1], "jpeg")
        raw, lossy = ensemble.predict(frame.rgb, ()).depth, ensemble.predict(jpeg, ()).depth
        rows.append((float(np.mean(np.abs(lossy - raw) / raw)), float(np.abs(lossy - raw).max() * 1e3),
                     depth_metrics(raw, frame.depth)["abs_rel"], depth_metrics(lossy, frame.depth)["abs_rel"]))
        print(f"scene {seed}: AbsRel of the JPEG depth against the raw one {rows[-1][0]:.4f}, largest difference "
              f"{rows[-1][1]:.2f} mm; AbsRel against ground truth {rows[-1][2]:.4f} (raw) {rows[-1][3]:.4f} (JPEG)")
    r = np.asarray(rows)
    print(f"\n{args.weights or 'default'}, JPEG quality {args.quality}, {len(r)} scenes at {width}x{height}: AbsRel of "
          f"the difference {r[:, 0].mean():.4f} (worst scene {r[:, 0].max():.4f}), largest {r[:, 1].max():.2f} mm; "
          f"AbsRel against ground truth {r[:, 2].mean():.4f} raw -> {r[:, 3].mean():.4f} JPEG")
    print(f"machine: {platform.processor() or platform.machine()}, {datetime.date.today()}; reproduce: python -m "
          f"bench.jpeg_depth --weights {args.weights or 'default'} --seeds {args.seeds} --quality {args.quality}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
