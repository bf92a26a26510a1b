"""Capacitance touch sensor at the probe tip and its threshold + debounce contact detector.

The signal (pF) is baseline + slow drift + clipped white noise + a sharp sigmoid step in the tip's signed
distance to tissue. The step is centred ``indentation_m`` inside the undeformed surface: soft mucosa gives
way under the wire before the electrical contact registers, which biases touched depths slightly deep.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm_config import SensorConfig


def contact_signal_pf(signed_distance_m: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Noise-free rise of the capacitance (pF above baseline) at tip signed distances (m, + in free space)."""
    x = (np.asarray(signed_distance_m, dtype=np.float64) + cfg.indentation_m) / cfg.transition_width_m
    return cfg.contact_step_pf / (1.0 + np.exp(np.clip(x, -60.0, 60.0)))


class CapacitanceSensor:
    """One probe's sensor: drift slope drawn at construction, noise drawn per sample from ``rng``."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.drift_pf_s = float(rng.uniform(-cfg.drift_rate_pf_s, cfg.drift_rate_pf_s))
        self.offset_pf = float(rng.normal(0.0, 0.05 * cfg.contact_step_pf))   # baseline varies probe to probe

    def sample(self, signed_distance_m: np.ndarray, time_s: np.ndarray) -> np.ndarray:
        """Raw readings (pF) at tip signed distances and sample times (s since the probe started)."""
        c = self.cfg
        sd = np.asarray(signed_distance_m, dtype=np.float64)
        noise = np.clip(self.rng.normal(0.0, 1.0, sd.shape), -c.noise_clip_sigma, c.noise_clip_sigma) * c.noise_std_pf
        return (c.baseline_pf + self.offset_pf + self.drift_pf_s * np.asarray(time_s) + noise
                + contact_signal_pf(sd, c))


@dataclass
class Detection:
    """Indices into a signal: first sample above threshold, and the confirmed contact (start of the
    first run of ``debounce_samples`` samples above threshold); -1 where not (yet) seen."""

    first_crossing: int
    contact: int


def detect_contact(signal_pf: np.ndarray, tare_pf: float, cfg: SensorConfig) -> Detection:
    """Threshold + debounce over a whole signal (vectorised): where contact was first felt and confirmed."""
    above = np.asarray(signal_pf) > tare_pf + cfg.threshold_pf
    if not above.any():
        return Detection(-1, -1)
    first = int(np.argmax(above))
    n = cfg.debounce_samples
    if len(above) < n:
        return Detection(first, -1)
    runs = np.convolve(above.astype(np.int32), np.ones(n, dtype=np.int32), mode="valid") == n
    return Detection(first, int(np.argmax(runs)) if runs.any() else -1)
