"""The airway's signed distance field as compiled per-point code, and the renderer's sphere tracer over it.

One implementation of the field (AirwayScene's geometry: bent tube with cartilage rings, flat posterior
membrane, carina with two closed bronchus stubs, tumours) serves every caller: the renderer traces rays through
it here, in parallel over rays, and ``AirwayScene.sdf_mm`` / ``components_mm`` / ``signed_distance`` (shading,
camera placement, the arm's contact model) evaluate it on point arrays. Compiled with numba (``nogil`` serial
kernels, run on one thread per core for large batches; cached on disk after the first run) because eager tensor
code pays a dispatch per small op, and a sphere trace's grazing rays need many steps. Millimetres in the airway's world frame, float64.
"""
from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np
from numba import njit
from torch import get_num_threads as torch_threads

__all__ = ["FieldParams", "pack_field", "field_components", "field_sdf", "field_normals", "trace_rays",
           "ALONG_STEP_MM", "OMEGA", "PARALLEL_MIN_POINTS"]

#: The field's terms that depend on z alone (bent centreline, radius, cartilage-ring profile) are tabulated at
#: this spacing from ALONG_FROM_MM to ALONG_BEYOND_MM past the carina and interpolated linearly (exact outside):
#: four transcendentals less per point; the interpolation error is below 1 um (a test checks it against the
#: exact terms), under the renderer's 4 um stopping tolerance.
ALONG_STEP_MM = 0.01
ALONG_FROM_MM = -30.0
ALONG_BEYOND_MM = 60.0
#: The sphere tracer's over-relaxation while the unbound spheres still overlap (Keinert et al. 2014).
OMEGA = 1.6
#: Fewer points than this are evaluated on the calling thread (the arm model asks for a handful at a time).
PARALLEL_MIN_POINTS = 2048


class FieldParams(NamedTuple):
    """The field's constants as arrays (what the compiled code reads); build with :func:`pack_field`."""

    scalars: np.ndarray       # (16,): radius, length, radius wave (amplitude, wavelength, phase), taper, ring pitch,
                              # ring sharpness, ring height (mm), posterior fraction, cos / sin of the posterior
                              # angle, branch radius (share of the radius), table start z (mm), 1 / table step, spare
    bend: np.ndarray          # (4, 2): amplitude, 2 pi / wavelength, phase, amplitude * sin(phase) per axis x, y
    branches: np.ndarray      # (2, 7): start (3), direction (3), |direction|^2
    tumours: np.ndarray       # (T, 19): centre (3), 1 / stretch (3), radius, amplitudes (4), phases (4),
                              # Lipschitz scale, sum of |amplitudes|, spare (2)
    along: np.ndarray         # (M, 4): centreline x, y, radius and ring profile
                              # at z = ALONG_FROM_MM + m * ALONG_STEP_MM


def pack_field(params: dict, bend: np.ndarray, branch_axes: list, tumours: np.ndarray, centres: np.ndarray
               ) -> FieldParams:
    """The compiled field's constants for a scene: ``params`` its dict, ``bend`` (3, 2) amplitude / wavelength /
    phase per axis, ``branch_axes`` the two (start, end) stub axes, ``tumours`` (T, 15) and their centres (T, 3)."""
    a, lam, ph = (np.asarray(r, dtype=np.float64) for r in bend)
    amp, wl, wph = params["radius_wave"]
    post = params["posterior_angle"]
    scalars = np.array([params["radius_mm"], params["length_mm"], amp, wl, wph, params["taper"],
                        params["ring_pitch_mm"], params["ring_sharpness"], params["ring_height_mm"],
                        params["posterior_fraction"], math.cos(post), math.sin(post), params["branch_radius"],
                        0.0, 0.0, 0.0], dtype=np.float64)
    bend_k = np.stack([a, 2 * np.pi / lam, ph, a * np.sin(ph)]).astype(np.float64)
    branches = np.array([[*s, *(e - s), float(np.dot(e - s, e - s))] for s, e in branch_axes], dtype=np.float64)
    t = np.asarray(tumours, dtype=np.float64).reshape(-1, 15)
    tum = np.zeros((len(t), 19), dtype=np.float64)
    if len(t):
        tum[:, 0:3] = centres
        tum[:, 3:6] = 1.0 / t[:, 4:7]
        tum[:, 6] = t[:, 2]
        tum[:, 7:11] = t[:, 7:11]
        tum[:, 11:15] = t[:, 11:15]
        tum[:, 15] = 0.9 * t[:, 4:7].min(1)
        tum[:, 16] = np.abs(t[:, 7:11]).sum(1)          # the bump's largest |relative| height (a bound)
    scalars[13], scalars[14] = ALONG_FROM_MM, 1.0 / ALONG_STEP_MM
    z = ALONG_FROM_MM + ALONG_STEP_MM * np.arange(int((params["length_mm"] + ALONG_BEYOND_MM - ALONG_FROM_MM)
                                                      / ALONG_STEP_MM) + 2)
    return FieldParams(scalars, bend_k, branches, tum, _along_table(z, scalars, bend_k))


@njit(cache=True, inline="always")
def _smooth_max(a: float, b: float, k: float) -> float:
    """Polynomial smooth maximum (union of free space with a rounded seam of width ~k)."""
    h = min(max(0.5 + 0.5 * (a - b) / k, 0.0), 1.0)
    return b + (a - b) * h + k * h * (1.0 - h)


@njit(cache=True, inline="always")
def _smooth_min(a: float, b: float, k: float) -> float:
    return -_smooth_max(-a, -b, k)


@njit(cache=True, inline="always")
def _along_exact(z: float, s: np.ndarray, bend: np.ndarray) -> tuple[float, float, float, float]:
    """The terms of the field that depend on z alone: bent centreline (x, y), radius, ring profile in [0, 1]."""
    R0, L, amp, wl, wph, taper, pitch, sharp = s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7]
    cx = bend[0, 0] * math.sin(z * bend[1, 0] + bend[2, 0]) - bend[3, 0]
    cy = bend[0, 1] * math.sin(z * bend[1, 1] + bend[2, 1]) - bend[3, 1]
    radius = R0 * (1.0 + amp * math.sin(z * (2 * math.pi / wl) + wph) - taper * min(max(z / L, 0.0), 1.0))
    ring = (0.5 + 0.5 * math.cos(z * (2 * math.pi / pitch))) ** sharp
    return cx, cy, radius, ring


@njit(cache=True)
def _along_table(z: np.ndarray, s: np.ndarray, bend: np.ndarray) -> np.ndarray:
    out = np.empty((len(z), 4))
    for m in range(len(z)):
        out[m, 0], out[m, 1], out[m, 2], out[m, 3] = _along_exact(z[m], s, bend)
    return out


@njit(cache=True, inline="always")
def _along(z: float, s: np.ndarray, bend: np.ndarray, zt: np.ndarray) -> tuple[float, float, float, float]:
    """_along_exact, interpolated in the table where it covers z."""
    u = (z - s[13]) * s[14]
    if u >= 0.0 and u < zt.shape[0] - 1:
        m = int(u)
        f = u - m
        return (zt[m, 0] + f * (zt[m + 1, 0] - zt[m, 0]), zt[m, 1] + f * (zt[m + 1, 1] - zt[m, 1]),
                zt[m, 2] + f * (zt[m + 1, 2] - zt[m, 2]), zt[m, 3] + f * (zt[m + 1, 3] - zt[m, 3]))
    return _along_exact(z, s, bend)


@njit(cache=True, inline="always")
def _wall(x: float, y: float, z: float, s: np.ndarray, bend: np.ndarray, br: np.ndarray, zt: np.ndarray) -> float:
    """Free-space distance to the airway wall at one world point (mm)."""
    R0, L, ring_h, post_frac, ex, ey, branch_r = s[0], s[1], s[8], s[9], s[10], s[11], s[12]
    cx, cy, radius, ring = _along(z, s, bend, zt)                # bent centreline, radius, ring profile at z
    lx, ly = x - cx, y - cy
    rho = math.sqrt(lx * lx + ly * ly + 1e-9)
    # cartilage rings: C-shaped ridges on the anterior/lateral wall, absent on the posterior membrane
    along_post = lx * ex + ly * ey
    anterior = min(max((0.55 - along_post / rho) * 2.0, 0.0), 1.0)
    tube = radius - ring_h * ring * anterior - rho
    # flatter posterior membranous wall with gentle longitudinal folds
    membrane = post_frac * radius + 0.12 * math.sin(2.2 * (ly * ex - lx * ey)) - along_post
    wall = _smooth_min(tube, membrane, 1.5)
    wall = min(wall, L - z)                                  # the airway ends at the carina ...
    # ... except for two closed bronchus stubs; both start at z = br[:, 2] and run away from the camera, so below
    # that a stub is at most its radius - (start - z) (+ 0.25 of smooth_max), and 2 mm under the wall it leaves
    # smooth_max(wall, stubs, 2) = wall: skipped there
    radius_stub = branch_r * R0
    if z - br[0, 2] + radius_stub + 2.25 > wall:
        stubs = _smooth_max(_stub(x, y, z, br, 0, radius_stub), _stub(x, y, z, br, 1, radius_stub), 1.0)
        wall = _smooth_max(wall, stubs, 2.0)
    return min(wall, z + 25.0)                               # behind the camera: closed, never seen


@njit(cache=True, inline="always")
def _nearest_tumour(x: float, y: float, z: float, tum: np.ndarray, beyond: float) -> float:
    """Distance to the nearest tumour's bumpy surface (1e3 without one), leaving out the tumours whose lower bound
    is at least ``beyond`` (a caller that only needs values below it skips their sines; inf: all exact)."""
    tumour = 1e3
    for i in range(tum.shape[0]):
        rx = (x - tum[i, 0]) * tum[i, 3]
        ry = (y - tum[i, 1]) * tum[i, 4]
        rz = (z - tum[i, 2]) * tum[i, 5]
        r = math.sqrt(rx * rx + ry * ry + rz * rz) + 1e-9
        if (r - tum[i, 6] * (1.0 + tum[i, 16])) * tum[i, 15] >= beyond:
            continue
        ux, uy, uz = rx / r, ry / r, rz / r
        bump = (tum[i, 7] * math.sin(3 * ux + tum[i, 11]) + tum[i, 8] * math.sin(4 * uy + tum[i, 12])
                + tum[i, 9] * math.sin(5 * uz + tum[i, 13]) + tum[i, 10] * math.sin(7 * (ux + uy) + tum[i, 14]))
        tumour = min(tumour, (r - tum[i, 6] * (1.0 + bump)) * tum[i, 15])
    return tumour


@njit(cache=True, inline="always")
def _components(x: float, y: float, z: float, s: np.ndarray, bend: np.ndarray, br: np.ndarray,
                tum: np.ndarray, zt: np.ndarray) -> tuple[float, float]:
    """Free-space distance to the airway wall and to the nearest tumour at one world point (mm)."""
    return _wall(x, y, z, s, bend, br, zt), _nearest_tumour(x, y, z, tum, math.inf)


@njit(cache=True, inline="always")
def _stub(x: float, y: float, z: float, br: np.ndarray, b: int, radius: float) -> float:
    """Free-space distance inside bronchus stub b (a capsule of ``radius`` around its axis segment)."""
    rx, ry, rz = x - br[b, 0], y - br[b, 1], z - br[b, 2]
    h = min(max((rx * br[b, 3] + ry * br[b, 4] + rz * br[b, 5]) / br[b, 6], 0.0), 1.0)
    dx, dy, dz = rx - h * br[b, 3], ry - h * br[b, 4], rz - h * br[b, 5]
    return radius - math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always")
def _sdf(x: float, y: float, z: float, s: np.ndarray, bend: np.ndarray, br: np.ndarray, tum: np.ndarray,
         zt: np.ndarray) -> float:
    """Signed distance (mm, positive in the lumen) to any tissue at one world point."""
    wall = _wall(x, y, z, s, bend, br, zt)
    # a tumour at least 1 mm (the blend width) farther than the wall leaves smooth_min = wall: skip its sines
    return _smooth_min(wall, _nearest_tumour(x, y, z, tum, wall + 1.0), 1.0)


@njit(cache=True, nogil=True)
def _components_strided(q: np.ndarray, first: int, step: int, wall: np.ndarray, tumour: np.ndarray,
                        s, bend, br, tum, zt) -> None:
    for i in range(first, q.shape[0], step):
        wall[i], tumour[i] = _components(q[i, 0], q[i, 1], q[i, 2], s, bend, br, tum, zt)


@njit(cache=True, nogil=True)
def _sdf_strided(q: np.ndarray, first: int, step: int, out: np.ndarray, s, bend, br, tum, zt) -> None:
    for i in range(first, q.shape[0], step):
        out[i] = _sdf(q[i, 0], q[i, 1], q[i, 2], s, bend, br, tum, zt)


@njit(cache=True, inline="always")
def _normal(x: float, y: float, z: float, h: float, s: np.ndarray, bend: np.ndarray, br: np.ndarray,
            tum: np.ndarray, zt: np.ndarray) -> tuple[float, float, float]:
    """Unit gradient of the field at one point: tetrahedral finite differences with offsets of h (mm)."""
    gx = gy = gz = 0.0
    for kx, ky, kz in ((1.0, -1.0, -1.0), (-1.0, -1.0, 1.0), (-1.0, 1.0, -1.0), (1.0, 1.0, 1.0)):
        d = _sdf(x + h * kx, y + h * ky, z + h * kz, s, bend, br, tum, zt)
        gx, gy, gz = gx + kx * d, gy + ky * d, gz + kz * d
    norm = max(math.sqrt(gx * gx + gy * gy + gz * gz), 1e-9)
    return gx / norm, gy / norm, gz / norm


@njit(cache=True, nogil=True)
def _normals_strided(q: np.ndarray, first: int, step: int, h: float, out: np.ndarray, s, bend, br, tum, zt) -> None:
    for i in range(first, q.shape[0], step):
        out[i, 0], out[i, 1], out[i, 2] = _normal(q[i, 0], q[i, 1], q[i, 2], h, s, bend, br, tum, zt)


@njit(cache=True, inline="always")
def _trace_ray(ox: float, oy: float, oz: float, dx: float, dy: float, dz: float, max_t: float, max_steps: int,
               relaxation: float, omega0: float, s, bend, br, tum, zt) -> tuple[float, bool]:
    """One ray's over-relaxed sphere trace (see trace_rays): its t (mm) and whether it hit."""
    t, omega, prev_r, step = 0.0, omega0, 0.0, 0.0
    for _ in range(max_steps):
        sd = _sdf(ox + dx * t, oy + dy * t, oz + dz * t, s, bend, br, tum, zt)
        r = abs(sd)
        fail = omega > 1.0 and r + prev_r < step           # overshot: step back, relax from here on
        if fail:
            step = step * (1.0 - omega)
            omega = 1.0
        else:
            step = relaxation * sd * (omega / relaxation if omega > 1.0 else 1.0)
        t += step
        prev_r = r
        if t > max_t:
            return t, False
        if not fail and r < 0.004 + 5e-4 * t:
            return t, True
    return t, False


@njit(cache=True, nogil=True)
def _trace_strided(origins: np.ndarray, dirs: np.ndarray, max_t: np.ndarray, first: int, step_i: int,
                   max_steps: int, relaxation: float, omega0: float, t_out: np.ndarray, hit: np.ndarray,
                   s, bend, br, tum, zt) -> None:
    for i in range(first, dirs.shape[0], step_i):
        t_out[i], hit[i] = _trace_ray(origins[i, 0], origins[i, 1], origins[i, 2], dirs[i, 0], dirs[i, 1],
                                      dirs[i, 2], max_t[i], max_steps, relaxation, omega0, s, bend, br, tum, zt)


def _points(q_mm: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(q_mm, dtype=np.float64).reshape(-1, 3)


def _workers() -> int:
    """Threads to spread a large batch over: the cores this process may use (torch's thread count)."""
    return max(1, min(torch_threads(), 16))


def _run(kernel, n: int, before: tuple, after: tuple) -> None:
    """kernel(*before, first, step, *after) over indices first::step: on the calling thread for small n, else on
    one thread per worker (the kernels release the GIL; interleaved indices balance rays of unequal length)."""
    workers = _workers() if n >= PARALLEL_MIN_POINTS else 1
    threads = [threading.Thread(target=kernel, args=(*before, k, workers, *after)) for k in range(1, workers)]
    for th in threads:
        th.start()
    kernel(*before, 0, workers, *after)
    for th in threads:
        th.join()


def field_components(field: FieldParams, q_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) distances (mm) to the airway wall and to the nearest tumour at world points ``q_mm`` (N, 3)."""
    q = _points(q_mm)
    wall, tumour = np.empty(len(q)), np.empty(len(q))
    _run(_components_strided, len(q), (q,), (wall, tumour, *field))
    return wall, tumour


def field_sdf(field: FieldParams, q_mm: np.ndarray) -> np.ndarray:
    """(N,) signed distance (mm, positive in the lumen) to any tissue at world points ``q_mm`` (N, 3)."""
    q = _points(q_mm)
    out = np.empty(len(q))
    _run(_sdf_strided, len(q), (q,), (out, *field))
    return out


def field_normals(field: FieldParams, q_mm: np.ndarray, h_mm: float = 0.03) -> np.ndarray:
    """(N, 3) unit surface normals at world points ``q_mm`` (N, 3): the tetrahedral finite-difference gradient
    of the field with offsets of ``h_mm`` (four evaluations per point)."""
    q = _points(q_mm)
    out = np.empty((len(q), 3))
    _run(_normals_strided, len(q), (q,), (float(h_mm), out, *field))
    return out


def trace_rays(field: FieldParams, origins: np.ndarray, dirs: np.ndarray, max_t: np.ndarray, max_steps: int,
               relaxation: float, omega: float = OMEGA) -> tuple[np.ndarray, np.ndarray]:
    """Over-relaxed sphere tracing (Keinert et al. 2014) of rays origins + t * dirs (mm) through the field:
    t (N,) and a hit mask (N,); a ray is dropped past ``max_t`` or after ``max_steps`` steps (no hit). Steps of
    ``omega`` * sdf while the unbound spheres still overlap, then ``relaxation`` * sdf; this halves the step
    count of rays that graze the airway wall."""
    d = _points(dirs)
    o = np.ascontiguousarray(np.broadcast_to(_points(origins), d.shape))
    t, hit = np.zeros(len(d)), np.zeros(len(d), dtype=np.bool_)
    m = np.ascontiguousarray(max_t, dtype=np.float64).reshape(-1)
    _run(_trace_strided, len(d), (o, d, m), (int(max_steps), float(relaxation), float(omega), t, hit, *field))
    return t, hit

