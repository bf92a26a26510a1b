"""Tissue shading as compiled per-point code: procedural mucosa / vessel / cartilage / tumour textures, bump-mapped
normals and the light at the camera, for the surface points of a sphere trace.

The textures are band-limited wave noise (sums of random plane waves, with an analytic gradient for the bump
map), drawn from the scene's ``noise_seed`` with torch's generator so that every scene keeps the look it had in
the eager torch shader this replaced. Compiled with numba for the same reason as the field (airway_field): eager
tensor code pays a dispatch per small op. airway_render.py owns the camera response.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from numba import njit

from .airway_field import OMEGA, FieldParams, _nearest_tumour, _normal, _points, _run, _trace_ray, _wall

__all__ = ["ShadingParams", "pack_shading", "shade_hits", "shade_surface_points", "trace_and_shade",
           "wave_noise"]

#: Light falloff is inverse-square, 1 at this distance from the camera (mm).
REFERENCE_DISTANCE_MM = 10.0
#: Offsets (mm) of the tetrahedral finite differences that give the geometric normal.
NORMAL_STEP_MM = 0.03
BUMP_STRENGTH = 0.9
#: The waves' sines are read from a table of this many samples per period, linearly interpolated: error below
#: 3e-7 (far under a grey level), several times cheaper than libm for the ~44 waves summed at each pixel.
SIN_TABLE_SIZE = 4096
_SIN_TABLE = np.sin(np.arange(SIN_TABLE_SIZE + 1) * (2 * np.pi / SIN_TABLE_SIZE))
#: (seed offset, frequency [1/mm], waves, anisotropy) of the five noise fields, in the order the kernel reads them:
#: mucosal mottle, submucosal vessels, tumour texture, tumour blotches, mucosal relief (the bump map).
NOISES = ((0, 0.3, 12, (1.0, 1.0, 1.0)), (7, 0.15, 16, (1.0, 1.0, 0.5)), (13, 0.6, 12, (1.0, 1.0, 1.0)),
          (29, 0.25, 12, (1.0, 1.0, 1.0)), (3, 1.6, 16, (1.0, 1.0, 1.0)))


class ShadingParams(NamedTuple):
    """A scene's shading constants as arrays (what the compiled code reads); build with :func:`pack_shading`."""

    waves: np.ndarray      # (sum of waves, 5): wave vector (3, 1/mm), phase, amplitude, the NOISES one after another
    first: np.ndarray      # (len(NOISES) + 1,) int64: row of each noise's first wave, then the total
    scalars: np.ndarray    # (12,): texture contrast, vessel density, ring pitch (mm), ring sharpness, specular,
                           # shininess, mucosa RGB (3), tumour RGB (3)


def wave_noise(seed: int, frequency: float, waves: int = 12, anisotropy=(1.0, 1.0, 1.0)) -> np.ndarray:
    """(waves, 5) plane waves of one noise field: three octaves of wavelengths, amplitudes ∝ wavelength summing
    to 1; noise(p) = 0.5 + 0.5 * sum(amp * sin(k . p + phase)) lies in [0, 1]."""
    g = torch.Generator().manual_seed(int(seed) & 0x7FFFFFFF)
    k = torch.randn(waves, 3, generator=g)
    k = k / torch.linalg.norm(k, dim=1, keepdim=True) * torch.tensor(anisotropy)
    scale = frequency * (2.0 ** torch.linspace(0.0, 2.0, waves))
    phase = torch.rand(waves, generator=g) * 2 * math.pi
    amp = 1.0 / scale
    return torch.cat([k * scale[:, None], phase[:, None], (amp / amp.sum())[:, None]], 1).double().numpy()


def pack_shading(params: dict) -> ShadingParams:
    """The shading constants of a scene from its parameter dict (AirwayScene.params)."""
    seed = int(params["noise_seed"])
    tables = [wave_noise(seed + offset, freq, n, aniso) for offset, freq, n, aniso in NOISES]
    first = np.cumsum([0] + [len(t) for t in tables]).astype(np.int64)
    scalars = np.array([params["texture_contrast"], params["vessel_density"], params["ring_pitch_mm"],
                        params["ring_sharpness"], params["specular"], params["shininess"], *params["mucosa_rgb"],
                        *params["tumour_rgb"]], dtype=np.float64)
    return ShadingParams(np.ascontiguousarray(np.concatenate(tables)), first, scalars)


@njit(cache=True, inline="always")
def _sin(a: float) -> float:
    x = a * (SIN_TABLE_SIZE / (2.0 * math.pi))
    i = math.floor(x)
    j = int(i) & (SIN_TABLE_SIZE - 1)         # the period: SIN_TABLE_SIZE is a power of two
    return _SIN_TABLE[j] + (x - i) * (_SIN_TABLE[j + 1] - _SIN_TABLE[j])


@njit(cache=True, inline="always")
def _noise(x: float, y: float, z: float, w: np.ndarray, first: int, last: int) -> float:
    acc = 0.0
    for j in range(first, last):
        acc += _sin(x * w[j, 0] + y * w[j, 1] + z * w[j, 2] + w[j, 3]) * w[j, 4]
    return 0.5 + 0.5 * acc


@njit(cache=True, inline="always")
def _clamp01(v: float) -> float:
    return min(max(v, 0.0), 1.0)


@njit(cache=True, inline="always")
def _shade(x: float, y: float, z: float, dx: float, dy: float, dz: float, dist: float, waves: np.ndarray,
           first: np.ndarray, c: np.ndarray, s, bend, br, tum, zt) -> tuple[float, float, float, int]:
    """Linear RGB radiance and tissue class (1 wall, 2 tumour) of surface point (x, y, z) seen along unit
    (dx, dy, dz) from ``dist`` mm away: the airway field's geometry, then :func:`_radiance`."""
    wall = _wall(x, y, z, s, bend, br, zt)
    is_tumour = _nearest_tumour(x, y, z, tum, wall) < wall    # tumours bound to lie beyond the wall: skipped
    nx, ny, nz = _normal(x, y, z, NORMAL_STEP_MM, s, bend, br, tum, zt)
    r, g, b = _radiance(x, y, z, nx, ny, nz, dx, dy, dz, dist, is_tumour, waves, first, c)
    return r, g, b, 2 if is_tumour else 1


@njit(cache=True, inline="always")
def _radiance(x: float, y: float, z: float, nx: float, ny: float, nz: float, dx: float, dy: float, dz: float,
              dist: float, is_tumour: bool, waves: np.ndarray, first: np.ndarray, c: np.ndarray
              ) -> tuple[float, float, float]:
    """Linear RGB radiance of surface point (x, y, z) (mm, world) with unit geometric normal (nx, ny, nz), seen
    along unit (dx, dy, dz) from ``dist`` mm away by a camera carrying the light: any source's surfaces."""
    contrast = c[0]
    # bump map: tilt the normal against the tangential gradient of the relief noise
    gx = gy = gz = 0.0
    for j in range(first[4], first[5]):
        g = 0.5 * _sin(x * waves[j, 0] + y * waves[j, 1] + z * waves[j, 2] + waves[j, 3] + 0.5 * math.pi) \
            * waves[j, 4]
        gx, gy, gz = gx + g * waves[j, 0], gy + g * waves[j, 1], gz + g * waves[j, 2]
    gn = gx * nx + gy * ny + gz * nz
    bx = nx - BUMP_STRENGTH * (gx - gn * nx)
    by = ny - BUMP_STRENGTH * (gy - gn * ny)
    bz = nz - BUMP_STRENGTH * (gz - gn * nz)
    norm = max(math.sqrt(bx * bx + by * by + bz * bz), 1e-9)
    cos = max(-(bx * dx + by * dy + bz * dz) / norm, 0.0)
    if is_tumour:
        texture = 1.0 + contrast * 1.2 * (_noise(x, y, z, waves, first[2], first[3]) - 0.5)
        blotch = _clamp01((_noise(x, y, z, waves, first[3], first[4]) - 0.55) / 0.2)
        r = c[9] * texture * (1.0 - 0.3 * blotch) + 0.7 * 0.3 * blotch
        g = c[10] * texture * (1.0 - 0.3 * blotch) + 0.25 * 0.3 * blotch
        b = c[11] * texture * (1.0 - 0.3 * blotch) + 0.25 * 0.3 * blotch
    else:
        mottle = 1.0 + contrast * 0.9 * (_noise(x, y, z, waves, first[0], first[1]) - 0.5)
        # submucosal vessels: thin ridges of a noise field, darker and redder
        ridge = 1.0 - abs(2.0 * _noise(x, y, z, waves, first[1], first[2]) - 1.0)
        vessel = _clamp01((ridge - 0.9) / 0.06) * c[1] * contrast
        # cartilage rings show through as paler bands
        ring = 0.12 * contrast * (0.5 + 0.5 * math.cos(2 * math.pi * z / c[2])) ** c[3]
        r = c[6] * mottle * (1.0 - 0.55 * vessel) + 0.35 * 0.55 * vessel + ring
        g = c[7] * mottle * (1.0 - 0.55 * vessel) + 0.02 * 0.55 * vessel + 0.8 * ring
        b = c[8] * mottle * (1.0 - 0.55 * vessel) + 0.04 * 0.55 * vessel + 0.75 * ring
    falloff = (REFERENCE_DISTANCE_MM / max(dist, 1.0)) ** 2
    diffuse = 0.92 * cos + 0.06
    spec = c[4] * cos ** c[5]
    return ((_clamp01(r) * diffuse + spec) * falloff, (_clamp01(g) * diffuse + 0.97 * spec) * falloff,
            (_clamp01(b) * diffuse + 0.92 * spec) * falloff)


@njit(cache=True, nogil=True)
def _shade_strided(origins: np.ndarray, dirs: np.ndarray, t: np.ndarray, first_i: int, step_i: int,
                   waves: np.ndarray, first: np.ndarray, c: np.ndarray, radiance: np.ndarray, tissue: np.ndarray,
                   s, bend, br, tum, zt) -> None:
    for i in range(first_i, dirs.shape[0], step_i):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        radiance[i, 0], radiance[i, 1], radiance[i, 2], tissue[i] = _shade(
            origins[i, 0] + t[i] * dx, origins[i, 1] + t[i] * dy, origins[i, 2] + t[i] * dz, dx, dy, dz, t[i],
            waves, first, c, s, bend, br, tum, zt)


@njit(cache=True, nogil=True)
def _shade_surface_strided(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, dist: np.ndarray,
                           tissue: np.ndarray, first_i: int, step_i: int, waves: np.ndarray, first: np.ndarray,
                           c: np.ndarray, radiance: np.ndarray) -> None:
    for i in range(first_i, dirs.shape[0], step_i):
        radiance[i, 0], radiance[i, 1], radiance[i, 2] = _radiance(
            points[i, 0], points[i, 1], points[i, 2], normals[i, 0], normals[i, 1], normals[i, 2], dirs[i, 0],
            dirs[i, 1], dirs[i, 2], dist[i], tissue[i] == 2, waves, first, c)


@njit(cache=True, nogil=True)
def _trace_shade_strided(origins: np.ndarray, dirs: np.ndarray, max_t: np.ndarray, first_i: int, step_i: int,
                         max_steps: int, relaxation: float, omega0: float, waves: np.ndarray, first: np.ndarray,
                         c: np.ndarray, t_out: np.ndarray, hit: np.ndarray, radiance: np.ndarray,
                         tissue: np.ndarray, s, bend, br, tum, zt) -> None:
    for i in range(first_i, dirs.shape[0], step_i):
        ox, oy, oz, dx, dy, dz = origins[i, 0], origins[i, 1], origins[i, 2], dirs[i, 0], dirs[i, 1], dirs[i, 2]
        t, h = _trace_ray(ox, oy, oz, dx, dy, dz, max_t[i], max_steps, relaxation, omega0, s, bend, br, tum, zt)
        t_out[i], hit[i] = t, h
        if h:
            radiance[i, 0], radiance[i, 1], radiance[i, 2], tissue[i] = _shade(
                ox + t * dx, oy + t * dy, oz + t * dz, dx, dy, dz, t, waves, first, c, s, bend, br, tum, zt)
        else:
            radiance[i, 0] = radiance[i, 1] = radiance[i, 2] = 0.0
            tissue[i] = 0


def trace_and_shade(field: FieldParams, shading: ShadingParams, origins_mm: np.ndarray, dirs: np.ndarray,
                    max_t_mm: np.ndarray, max_steps: int, relaxation: float, omega: float = OMEGA
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """airway_field.trace_rays and shade_hits in one pass per ray (no gathering of the hits in between): t (N,),
    the hit mask (N,), radiance (N, 3; 0 without a hit) and tissue class (N,; 0 without a hit)."""
    d = _points(dirs)
    o = np.ascontiguousarray(np.broadcast_to(_points(origins_mm), d.shape))
    m = np.ascontiguousarray(max_t_mm, dtype=np.float64).reshape(-1)
    t, hit = np.zeros(len(d)), np.zeros(len(d), dtype=np.bool_)
    radiance, tissue = np.empty((len(d), 3)), np.empty(len(d), dtype=np.uint8)
    _run(_trace_shade_strided, len(d), (o, d, m), (int(max_steps), float(relaxation), float(omega), *shading, t,
                                                   hit, radiance, tissue, *field))
    return t, hit, radiance, tissue


def shade_hits(field: FieldParams, shading: ShadingParams, origins_mm: np.ndarray, dirs: np.ndarray,
               t_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear radiance (N, 3) and tissue class (N,: 1 airway wall, 2 tumour) where rays ``origins_mm`` (N, 3) +
    ``t_mm`` (N,) * unit ``dirs`` (N, 3) meet the tissue, lit from the ray origins (the camera)."""
    d = _points(dirs)
    o = np.ascontiguousarray(np.broadcast_to(_points(origins_mm), d.shape))
    t = np.ascontiguousarray(t_mm, dtype=np.float64).reshape(-1)
    radiance, tissue = np.empty((len(d), 3)), np.empty(len(d), dtype=np.uint8)
    _run(_shade_strided, len(d), (o, d, t), (*shading, radiance, tissue, *field))
    return radiance, tissue


def shade_surface_points(shading: ShadingParams, points_mm: np.ndarray, normals: np.ndarray, dirs: np.ndarray,
                         dist_mm: np.ndarray, tissue: np.ndarray) -> np.ndarray:
    """Linear radiance (N, 3) of surface points ``points_mm`` (N, 3; world, mm) with unit normals (N, 3) facing the
    camera's side and tissue classes (N,: 1 wall, 2 tumour), seen along unit ``dirs`` (N, 3) from ``dist_mm`` (N,)
    away: the procedural airway's look for surfaces another source found (a mesh's ray hits)."""
    d = _points(dirs)
    p, n = _points(points_mm), _points(normals)
    t = np.ascontiguousarray(dist_mm, dtype=np.float64).reshape(-1)
    k = np.ascontiguousarray(tissue, dtype=np.uint8).reshape(-1)
    radiance = np.empty((len(d), 3))
    _run(_shade_surface_strided, len(d), (p, n, d, t, k), (*shading, radiance))
    return radiance
