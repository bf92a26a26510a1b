"""Compile the numba kernels once (``make venv`` runs ``python -m probemde_core.sim.precompile``), so the first
session, benchmark or test does not pay for the compilation; later runs load them from numba's on-disk cache."""
from __future__ import annotations

import time

import numpy as np

from .airway_field import PARALLEL_MIN_POINTS, field_components, field_normals, field_sdf, trace_rays
from .airway_render import render_views
from .airway import AirwayScene
from .mesh_scene import MeshScene
from .shading import pack_shading, shade_hits
from .stream_render import SurfaceRenderer


def compile_kernels() -> float:
    """Compile (or load from the cache) every airway_field and shading kernel on a small scene; the seconds it
    took."""
    t0 = time.perf_counter()
    scene = AirwayScene.from_seed(0)                                     # the table, the serial field
    render_views([scene], 64, 64)                                        # trace and shading (threaded)
    points = np.zeros((PARALLEL_MIN_POINTS, 3))
    for kernel in (field_sdf, field_components, field_normals):          # the threaded field, its parts, normals
        kernel(scene.field, points)
    dirs = np.tile([0.0, 0.0, 1.0], (PARALLEL_MIN_POINTS, 1))
    t, _ = trace_rays(scene.field, points, dirs, np.full(PARALLEL_MIN_POINTS, 50.0), 8, 0.8)   # trace alone
    shade_hits(scene.field, pack_shading(scene.params), points, dirs, t)                      # shading alone
    mesh = MeshScene.from_seed(0)                                       # the mesh's ray cast, shading, distance
    mesh.render(32, 32)
    SurfaceRenderer(mesh, 32, 32).render(mesh.camera_to_world)         # the moving camera's raster and shading
    mesh.signed_distance(np.zeros((4, 3)))
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"numba kernels compiled (or loaded from the cache) in {compile_kernels():.1f} s")
