"""Calibrate the arm's touch depth offset and measure the touch noise the ensemble sees (``probemde calibrate``):
probe training scenes of known geometry as a session does, fit the errors robustly, write the trainer's config.

For every contact the error the ensemble would see is the measured depth minus the ground-truth depth of the
pixel the sensed point re-projects to (rounded to the grid, as the sparse map S stores it). The median error of
the *raw* touches (the tip's depth, before the sensor's offset) is the calibrated ``sensor.depth_offset_m`` of
config/arm.yaml; the robust fit of the errors after the configured offset is what ``probemde train`` draws touch
noise from (profile key ``training.touch_noise``).
"""
from __future__ import annotations

import datetime
import platform
from typing import Callable

import numpy as np

from probemde_core.arm.touch import ArmTouch
from probemde_core.arm.workspace import reachability_mask
from probemde_core.config import split_seed_ranges
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.scene import render_frame

#: Errors beyond this many robust spreads from the bias count as slips.
SLIP_SPREADS = 4.0


def measure(cfgs: tuple, scenes: int, probes: int, resolution: int, seed: int = 0,
            on_scene: Callable[[int, int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-contact depth errors (m) at the re-projected grid pixel, raw (the tip's depth) and after the sensor's
    configured depth offset, and the number of probes attempted, with the arms ``cfgs`` on the first ``scenes``
    training scenes (``probes`` random reachable pixels each, at ``resolution`` pixels a side). ``on_scene(seed,
    contacts, attempts)`` is called after each scene with the totals so far."""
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
        if on_scene is not None:
            on_scene(first + k, len(measured), attempts)
    return np.asarray(raw), np.asarray(measured), attempts


def fit(errors_m: np.ndarray) -> dict[str, float]:
    """Bias (median), spread (1.4826 MAD), slip share and slip spread (metres) of touch errors; slips are the
    errors beyond SLIP_SPREADS spreads (occlusion edges, a touch landing on another surface)."""
    bias = float(np.median(errors_m))
    spread = float(1.4826 * np.median(np.abs(errors_m - bias)))
    slips = np.abs(errors_m - bias) > SLIP_SPREADS * spread
    return {"bias_m": bias, "std_m": spread, "slip_probability": float(slips.mean()),
            "slip_std_m": float(np.sqrt(np.mean((errors_m[slips] - bias) ** 2))) if slips.any() else 0.0}


def noise_yaml(model: dict[str, float], offset_m: float, contacts: int, attempts: int, written_by: str,
               day: datetime.date | None = None, machine: str | None = None) -> str:
    """The touch-noise config (config/touch_noise.yaml) of a ``fit``, with comments that say what it is and the
    command ``written_by`` that wrote it (``day`` and ``machine`` default to today's and this one's)."""
    day = day or datetime.date.today()
    machine = machine or platform.machine()
    lines = ["# Touch noise of the simulated arm, measured (not chosen): "
             "the error of a contact's depth against the",
             "# ground truth at the pixel it re-projects to, after the sensor's depth offset "
             f"({1e3 * offset_m:.3f} mm, config/arm.yaml).",
             "# `probemde train` adds noise drawn from it to the touched depths of training sparse sets",
             "# (profile key training.touch_noise; docs/MODEL_CARD.md).",
             f"# Written by: {written_by}",
             f"# on {day.isoformat()}, {machine} CPU, from {contacts} contacts "
             f"of {attempts} probes on training scenes (every arm, body check and standoff).",
             f"bias_m: {model['bias_m']:.7f}            # median error left after the offset",
             f"std_m: {model['std_m']:.7f}             # robust spread (1.4826 MAD): "
             "calibration, curvature, encoders",
             f"slip_probability: {model['slip_probability']:.4f}     # share of errors beyond "
             f"{SLIP_SPREADS:g} spreads (occlusion edges)",
             f"slip_std_m: {model['slip_std_m']:.7f}        # their spread around the bias"]
    return "\n".join(lines) + "\n"
