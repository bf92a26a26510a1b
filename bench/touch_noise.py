"""Calibrate the arm's touch depth offset and measure the touch noise the ensemble sees; write the trainer's config.

    python -m bench.touch_noise [--scenes N] [--probes P] [--resolution R] [--write config/touch_noise.yaml]

On the first N *training* scenes (config/dataset.yaml; never validation or test) -- phantoms of known geometry --
P random pixels each that the arms reach in the true depth are probed as a session probes them (every arm of the
system, fresh simulated arms per scene, the tube bodies checked against the true depth, the standoff approach).
For every contact the error the ensemble would see is the measured depth minus the ground-truth depth of the
pixel the sensed point re-projects to (rounded to the grid, as the sparse map S stores it). The median error of
the *raw* touches (the tip's depth, before the sensor's offset) is the calibrated ``sensor.depth_offset_m`` of
config/arm.yaml. The robust fit of the errors *after* the configured offset -- bias (median), spread
(1.4826 MAD), and the share and spread of slips (errors beyond 4 spreads: occlusion edges, a touch landing on
another surface) -- is what ``probemde train`` draws touch noise from (profile key ``training.touch_noise``).
"""
from __future__ import annotations

import argparse
import datetime
import platform
from pathlib import Path

import numpy as np

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.touch import ArmTouch
from probemde_core.arm.workspace import reachability_mask
from probemde_core.config import split_seed_ranges
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene

#: Errors beyond this many robust spreads from the bias count as slips.
SLIP_SPREADS = 4.0


def measure(cfgs: tuple, scenes: int, probes: int, resolution: int,
            seed: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-contact depth errors (m) at the re-projected grid pixel, raw (the tip's depth) and after the sensor's
    configured depth offset, and the number of probes attempted, with the arms ``cfgs``."""
    first = split_seed_ranges()["train"][0]
    rng = np.random.default_rng(seed)
    raw, measured, attempts = [], [], 0
    for k in range(scenes):
        scene = AirwayScene.from_seed(first + k)
        frame = render_frame(scene, resolution, resolution)
        depth = np.asarray(frame.depth, dtype=np.float64)
        v, u = np.nonzero(reachability_mask(frame.camera, depth, cfgs))
        if not len(u):
            continue
        touch = ArmTouch(scene, frame.camera, cfgs, np.random.default_rng([seed, first + k]))
        touch.see(depth, None)             # the rendered ground truth
        pick = rng.choice(len(u), size=min(probes, len(u)), replace=False)
        touch(np.stack([u[pick], v[pick]], axis=1).astype(np.float64))
        attempts += len(pick)
        for r in touch.results:
            if r.status != "contact" or r.measured_uv is None:
                continue
            uu, vv = (int(round(c)) for c in r.measured_uv)
            if 0 <= uu < resolution and 0 <= vv < resolution and np.isfinite(depth[vv, uu]):
                raw.append(float(r.sensed_tip_m[2]) - depth[vv, uu])
                measured.append(r.depth_m - depth[vv, uu])
        print(f"scene {first + k}: {len(measured)} contacts of {attempts} probes so far", flush=True)
    return np.asarray(raw), np.asarray(measured), attempts


def fit(errors_m: np.ndarray) -> dict:
    """Bias, spread, slip share and slip spread (metres) of touch errors."""
    bias = float(np.median(errors_m))
    spread = float(1.4826 * np.median(np.abs(errors_m - bias)))
    slips = np.abs(errors_m - bias) > SLIP_SPREADS * spread
    return {"bias_m": bias, "std_m": spread, "slip_probability": float(slips.mean()),
            "slip_std_m": float(np.sqrt(np.mean((errors_m[slips] - bias) ** 2))) if slips.any() else 0.0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--probes", type=int, default=15)
    p.add_argument("--resolution", type=int, default=64)
    p.add_argument("--write", type=Path, default=None, metavar="YAML", help="write the fitted config here")
    args = p.parse_args(argv)
    cfgs = load_arm_configs()
    raw, errors, attempts = measure(cfgs, args.scenes, args.probes, args.resolution)
    if not len(errors):
        print("no contact: nothing to fit")
        return 1
    offset = cfgs[0].sensor.depth_offset_m
    model = fit(errors)
    cmd = (f"python -m bench.touch_noise --scenes {args.scenes} --probes {args.probes} "
           f"--resolution {args.resolution}")
    print(f"{len(errors)} contacts of {attempts} probes on {args.scenes} training scenes at "
          f"{args.resolution}x{args.resolution}")
    print(f"raw touches: median error {1e3 * np.median(raw):+.3f} mm (the calibrated sensor.depth_offset_m; "
          f"config/arm.yaml has {1e3 * offset:.3f} mm)")
    print(f"after the configured offset: bias {1e3 * model['bias_m']:+.3f} mm, spread {1e3 * model['std_m']:.3f} mm, "
          f"slips {100 * model['slip_probability']:.1f} % (spread {1e3 * model['slip_std_m']:.2f} mm); "
          f"|error| p95 {1e3 * np.quantile(np.abs(errors), 0.95):.2f} mm")
    print(f"reproduce: {cmd}")
    if args.write is not None:
        lines = ["# Touch noise of the simulated arm, measured (not chosen): "
                 "the error of a contact's depth against the",
                 "# ground truth at the pixel it re-projects to, after the sensor's depth offset "
                 f"({1e3 * offset:.3f} mm, config/arm.yaml).",
                 "# `probemde train` adds noise drawn from it to the touched depths of training sparse sets",
                 "# (profile key training.touch_noise; docs/MODEL_CARD.md).",
                 f"# Written by: {cmd} --write {args.write}",
                 f"# on {datetime.date.today().isoformat()}, {platform.machine()} CPU, from {len(errors)} contacts "
                 f"of {attempts} probes on training scenes (every arm, body check and standoff).",
                 f"bias_m: {model['bias_m']:.7f}            # median error left after the offset",
                 f"std_m: {model['std_m']:.7f}             # robust spread (1.4826 MAD): "
                 "calibration, curvature, encoders",
                 f"slip_probability: {model['slip_probability']:.4f}     # share of errors beyond "
                 f"{SLIP_SPREADS:g} spreads (occlusion edges)",
                 f"slip_std_m: {model['slip_std_m']:.7f}        # their spread around the bias"]
        args.write.write_text("\n".join(lines) + "\n", encoding="utf-8")
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
