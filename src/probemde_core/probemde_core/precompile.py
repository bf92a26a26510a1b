"""Compile the numba kernels once (``make venv`` runs ``python -m probemde_core.precompile``), so the first
session, benchmark or test does not pay the ~10 s of compilation; later runs load them from numba's on-disk
cache in well under a second."""
from __future__ import annotations

import time

import numpy as np

from .airway_field import PARALLEL_MIN_POINTS, field_sdf
from .render import render_views
from .scene import AirwayScene


def compile_kernels() -> float:
    """Compile (or load from the cache) every airway_field kernel on a small scene; the seconds it took."""
    t0 = time.perf_counter()
    scene = AirwayScene.from_seed(0)                                     # the table, the serial field
    render_views([scene], 64, 64)                                        # trace, normals, components (threaded)
    field_sdf(scene.field, np.zeros((PARALLEL_MIN_POINTS, 3)))           # the threaded field
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"numba kernels compiled (or loaded from the cache) in {compile_kernels():.1f} s")
