"""`probemde calibrate`: calibrate the arm's touch depth offset and measure the touch noise the ensemble sees;
write the trainer's touch-noise config.

    probemde calibrate [--scenes N] [--probes P] [--resolution R] [--write config/touch_noise.yaml]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import MAX_RESOLUTION, positive_int

DESCRIPTION = """\
On the first N *training* scenes (config/dataset.yaml; never validation or test) -- phantoms of known geometry --
P random pixels each that the arms reach in the true depth are probed as a session probes them (every arm of the
system, fresh simulated arms per scene, the tube bodies checked against the true depth, the standoff approach).
For every contact the error the ensemble would see is the measured depth minus the ground-truth depth of the
pixel the sensed point re-projects to (rounded to the grid, as the sparse map S stores it). The median error of
the *raw* touches (the tip's depth, before the sensor's offset) is the calibrated sensor.depth_offset_m of
config/arm.yaml. The robust fit of the errors *after* the configured offset -- bias (median), spread
(1.4826 MAD), and the share and spread of slips (errors beyond 4 spreads: occlusion edges, a touch landing on
another surface) -- is what `probemde train` draws touch noise from (profile key training.touch_noise)."""


def _side(text: str) -> int:
    value = positive_int(text)
    if value > MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(f"resolution {value} is larger than {MAX_RESOLUTION} pixels a side")
    return value


def register(sub) -> None:
    """Add `probemde calibrate` to the command line."""
    p = sub.add_parser("calibrate", help="measure the arm's touch offset and noise for the trainer",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=positive_int, default=20,
                   help="training scenes probed, the first of config/dataset.yaml's train range (default %(default)s)")
    p.add_argument("--probes", type=positive_int, default=15,
                   help="random reachable pixels probed per scene (default %(default)s)")
    p.add_argument("--resolution", type=_side, default=64, metavar="R",
                   help="side of the square rendered frame in pixels, the grid the errors are taken on "
                        "(default %(default)s)")
    p.add_argument("--write", type=Path, default=None, metavar="YAML",
                   help="write the fitted touch-noise config here (e.g. config/touch_noise.yaml, what `probemde "
                        "train --touch-noise` reads)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from probemde_core.arm.arm_config import load_arm_configs
    from probemde_core.errors import ProbeMDEError
    from probemde_core.io_utils import atomic_write
    from probemde_core.sensing.touch_calibration import fit, measure, noise_yaml

    cfgs = load_arm_configs()
    raw, errors, attempts = measure(
        cfgs, args.scenes, args.probes, args.resolution,
        on_scene=lambda seed, contacts, tried: print(f"scene {seed}: {contacts} contacts of {tried} probes so far",
                                                     flush=True))
    if not len(errors):
        raise ProbeMDEError(f"no contact in {attempts} probes: nothing to fit")
    offset = cfgs[0].sensor.depth_offset_m
    model = fit(errors)
    cmd = f"probemde calibrate --scenes {args.scenes} --probes {args.probes} --resolution {args.resolution}"
    print(f"{len(errors)} contacts of {attempts} probes on {args.scenes} training scenes at "
          f"{args.resolution}x{args.resolution}")
    print(f"raw touches: median error {1e3 * np.median(raw):+.3f} mm (the calibrated sensor.depth_offset_m; "
          f"config/arm.yaml has {1e3 * offset:.3f} mm)")
    print(f"after the configured offset: bias {1e3 * model['bias_m']:+.3f} mm, spread {1e3 * model['std_m']:.3f} mm, "
          f"slips {100 * model['slip_probability']:.1f} % (spread {1e3 * model['slip_std_m']:.2f} mm); "
          f"|error| p95 {1e3 * np.quantile(np.abs(errors), 0.95):.2f} mm")
    print(f"reproduce: {cmd}")
    if args.write is not None:
        text = noise_yaml(model, offset, len(errors), attempts, f"{cmd} --write {args.write}")
        atomic_write(args.write, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
        print(f"wrote {args.write}")
    return 0
