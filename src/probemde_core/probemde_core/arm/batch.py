"""A batch of targets probed one probe per step (``touch.iter_probe_batch``), so its caller can serve other work
between probes and cancel the batch at the next safe point: the live arm driver steps it from a timer."""
from __future__ import annotations

from typing import Iterator

import numpy as np

from ..errors import ProbeMDEError
from .probe import ProbeResult


class SteppedBatch:
    """``n`` targets' probes, one per ``step``; ``results`` in the order of the targets (None: not probed, or the
    arm model refused it)."""

    def __init__(self, steps: Iterator[tuple[int, int, ProbeResult | ProbeMDEError]], n: int):
        self._steps = steps
        self.results: list[ProbeResult | None] = [None] * int(n)
        self.steps_done = 0
        self.done = False

    def step(self) -> tuple[int, int, ProbeResult | ProbeMDEError] | None:
        """Run the next probe: (target index, arm index, result or the arm model's error); None once all ran."""
        if self.done:
            return None
        try:
            i, k, result = next(self._steps)
        except StopIteration:
            self.done = True
            return None
        self.steps_done += 1
        if isinstance(result, ProbeResult):
            self.results[i] = result
        return i, k, result

    @property
    def unprobed(self) -> int:
        """Targets not probed yet (all that are left when the batch is cancelled)."""
        return 0 if self.done else len(self.results) - self.steps_done

    def contacts(self) -> np.ndarray:
        """(k, 5) x, y, z (camera_optical, m), u, v of the contacts so far, in the order of their targets (as the
        benchmark's ArmTouch returns them)."""
        rows = [[*r.sensed_point_m, *r.measured_uv] for r in self.results
                if r is not None and r.status == "contact" and r.measured_uv is not None]
        return np.reshape(np.asarray(rows, dtype=np.float64), (-1, 5))
