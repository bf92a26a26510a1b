"""Measure how the simulated arm's touches differ from exact ones, and write the trainer's touch-noise config.

    python -m bench.touch_noise [--scenes N] [--probes P] [--resolution R] [--write config/touch_noise.yaml]

On the first N *training* scenes (config/dataset.yaml; never validation or test), P random pixels each that the
arm reaches in the true depth are probed with a fresh simulated arm per scene. For every contact the error the
ensemble would see is the measured depth minus the ground-truth depth of the pixel the sensed point re-projects
to (rounded to the grid, as the sparse map S stores it). Its robust fit -- bias (median), spread (1.4826 MAD),
and the share and spread of slips (errors beyond 4 spreads: occlusion edges, a touch landing on another
surface) -- is what ``probemde train`` draws touch noise from (profile key ``training.touch_noise``).
"""
from __future__ import annotations

import argparse
import datetime
import platform
from pathlib import Path

import numpy as np

from probemde_core.arm.config import load_arm_config
from probemde_core.arm.probe import SimulatedArm, probe
from probemde_core.arm.workspace import reachability_mask
from probemde_core.config import split_seed_ranges
from probemde_core.render import render_frame
from probemde_core.scene import AirwayScene

#: Errors beyond this many robust spreads from the bias count as slips.
SLIP_SPREADS = 4.0


def measure(scenes: int, probes: int, resolution: int, seed: int = 0) -> tuple[np.ndarray, int]:
    """Per-contact depth errors (m) at the re-projected grid pixel, and the number of probes attempted."""
    cfg = load_arm_config()
    first = split_seed_ranges()["train"][0]
    rng = np.random.default_rng(seed)
    errors, attempts = [], 0
    for k in range(scenes):
        scene = AirwayScene.from_seed(first + k)
        frame = render_frame(scene, resolution, resolution)
        v, u = np.nonzero(reachability_mask(frame.camera, frame.depth, cfg))
        if not len(u):
            continue
        arm = SimulatedArm(cfg, np.random.default_rng([seed, first + k]))
        for i in rng.choice(len(u), size=min(probes, len(u)), replace=False):
            r = probe(scene, frame.camera, (u[i], v[i]), arm=arm)
            attempts += 1
            if r.status != "contact" or r.measured_uv is None:
                continue
            uu, vv = (int(round(c)) for c in r.measured_uv)
            if 0 <= uu < resolution and 0 <= vv < resolution and np.isfinite(frame.depth[vv, uu]):
                errors.append(r.depth_m - float(frame.depth[vv, uu]))
        print(f"scene {first + k}: {len(errors)} contacts of {attempts} probes so far", flush=True)
    return np.asarray(errors), attempts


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
    errors, attempts = measure(args.scenes, args.probes, args.resolution)
    if not len(errors):
        print("no contact: nothing to fit")
        return 1
    model = fit(errors)
    cmd = (f"python -m bench.touch_noise --scenes {args.scenes} --probes {args.probes} "
           f"--resolution {args.resolution}")
    print(f"{len(errors)} contacts of {attempts} probes on {args.scenes} training scenes at "
          f"{args.resolution}x{args.resolution}: bias {1e3 * model['bias_m']:+.3f} mm, spread "
          f"{1e3 * model['std_m']:.3f} mm, slips {100 * model['slip_probability']:.1f} % "
          f"(spread {1e3 * model['slip_std_m']:.2f} mm); |error| p95 {1e3 * np.quantile(np.abs(errors), 0.95):.2f} mm")
    print(f"reproduce: {cmd}")
    if args.write is not None:
        lines = ["# Touch noise of the simulated arm, measured (not chosen): the error of a contact's depth against the",
                 "# ground truth at the pixel it re-projects to. `probemde train` adds noise drawn from it to the",
                 "# touched depths of training sparse sets (profile key training.touch_noise; docs/MODEL_CARD.md).",
                 f"# Written by: {cmd} --write {args.write}",
                 f"# on {datetime.date.today().isoformat()}, {platform.machine()} CPU, from {len(errors)} contacts "
                 f"of {attempts} probes on training scenes.",
                 f"bias_m: {model['bias_m']:.7f}            # median error (the tissue's indentation shows as depth)",
                 f"std_m: {model['std_m']:.7f}             # robust spread (1.4826 MAD): calibration, curvature, encoders",
                 f"slip_probability: {model['slip_probability']:.4f}     # share of errors beyond "
                 f"{SLIP_SPREADS:g} spreads (occlusion edges)",
                 f"slip_std_m: {model['slip_std_m']:.7f}        # their spread around the bias"]
        args.write.write_text("\n".join(lines) + "\n", encoding="utf-8")
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
