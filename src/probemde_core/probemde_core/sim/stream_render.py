"""The moving camera's fast renderer: a scene's surface as a triangle mesh built once (a procedural airway's field
marching-cubed at SURFACE_PITCH_MM; a mesh scene's own mesh), rasterised from each new pose (every triangle's
pixels, each tested by the exact ray-triangle intersection of its pixel's ray, nearest kept: the first hits a ray
caster finds, in parallel bands of rows), then one compiled pass per pixel that shades the hit with the procedural
look (shading._radiance, the textures of the world point) and applies the camera response (airway_render._expose's
curve) with sensor noise drawn anew for every frame.

Why: the sphere tracer costs ~30 field evaluations per ray; the camera's rays against a fixed surface cost one
z-buffered rasterisation, so a camera moving through one anatomy reuses its geometry. The mesh lies within ~0.005
mm (median) of the field's surface (bench.camera_rate measures the depth against the tracer's); the stream's
ground-truth depth is the mesh's. The shading normal is the mesh's interpolated vertex normal, not the field's
finite-difference one.
"""
from __future__ import annotations

import hashlib
import json
import math
import threading
from typing import Any

import numpy as np
import trimesh
from numba import njit

from ..camera import PinholeCamera
from .airway_field import _run
from .airway_render import _VIEW_KEYS, FAR_LIMIT_M
from .frame import Frame
from .mesh import TUMOUR, WALL, AirwayMesh
from .sample_meshes import TUMOUR_RGBA, airway_scene_mesh
from .shading import ShadingParams, _radiance, pack_shading

__all__ = ["SurfaceRenderer", "stream_surface", "SURFACE_PITCH_MM"]

#: the marching-cubes pitch of a procedural airway's surface [mm] (the cross-check of bench.mesh_render: median
#: depth difference ~0.005 mm at 0.3 mm)
SURFACE_PITCH_MM = 0.3
#: triangles are clipped at this depth in front of the camera [m] (the sources keep 1.5 mm of clearance)
NEAR_M = 1e-4

_SURFACES: dict[str, AirwayMesh] = {}
_LOCK = threading.Lock()


def _geometry_key(params: dict[str, Any]) -> str:
    """A hash of an airway's geometry (its description without the view's fields)."""
    geometry = {k: v for k, v in params.items() if k not in _VIEW_KEYS}
    return hashlib.sha256(json.dumps(geometry, sort_keys=True).encode()).hexdigest()


def _airway_surface(scene: Any, pitch_mm: float) -> AirwayMesh:
    """The marching-cubes surface of a procedural airway in metres (world frame), tumour faces labelled; cached
    per geometry and pitch (every view of one airway shares it)."""
    key = f"{_geometry_key(scene.params)}:{pitch_mm}"
    with _LOCK:
        if key in _SURFACES:
            return _SURFACES[key]
    mm = airway_scene_mesh(scene, pitch_mm)
    labels = np.where((mm.visual.face_colors[:, :3] == TUMOUR_RGBA[:3]).all(1), TUMOUR, WALL).astype(np.uint8)
    mesh = trimesh.Trimesh(np.asarray(mm.vertices) * 1e-3, np.asarray(mm.faces), process=False)
    surface = AirwayMesh(mesh, labels, key, f"airway seed {scene.seed} (marching cubes, {pitch_mm} mm)", "m",
                         "RAS")
    with _LOCK:
        if len(_SURFACES) > 8:                                  # a node walking through seeds keeps a few
            _SURFACES.pop(next(iter(_SURFACES)))
        return _SURFACES.setdefault(key, surface)


def stream_surface(scene: Any, pitch_mm: float = SURFACE_PITCH_MM) -> AirwayMesh:
    """The triangle surface (metres, world frame) the fast renderer casts for ``scene``: a mesh scene's mesh, or
    a procedural airway's field marching-cubed at ``pitch_mm``; ValueError for other sources."""
    if isinstance(getattr(scene, "airway_mesh", None), AirwayMesh):
        return scene.airway_mesh
    if getattr(scene, "kind", None) == "airway":
        return _airway_surface(scene, float(pitch_mm))
    raise ValueError(f"camera_renderer 'mesh' renders airway and mesh scenes, not kind "
                     f"'{getattr(scene, 'kind', type(scene).__name__)}': use 'trace'")


#: the camera's gamma (1 / 2.2) as a table from [0, 1] in steps of 1 / 65535 to grey levels: at most one grey
#: level from the exact curve (airway_render._expose), in 0.1 % of values; several times cheaper than pow
GAMMA_TABLE = ((np.arange(65536) / 65535.0) ** (1.0 / 2.2) * 255.0 + 0.5).astype(np.uint8)


@njit(cache=True, inline="always")
def _gauss(key: np.uint64, index: np.uint64) -> float:
    """A standard normal number from a counter: splitmix64 of (key, index), its four 16-bit parts summed
    (Irwin-Hall, tails cut at 3.5 sigma); the same (key, index) always gives the same, any thread, any order."""
    z = key + index * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    m = np.uint64(0xFFFF)
    total = float(z & m) + float((z >> np.uint64(16)) & m) + float((z >> np.uint64(32)) & m) \
        + float(z >> np.uint64(48))
    return (total * (1.0 / 65536.0) - 2.0) * 1.7320508075688772


@njit(cache=True, nogil=True)
def _transform_strided(vertices: np.ndarray, first_i: int, step_i: int, rot: np.ndarray, origin: np.ndarray,
                       out: np.ndarray) -> None:
    """World points (N, 3) [m] into camera_optical: (p - origin) @ rot."""
    for i in range(first_i, vertices.shape[0], step_i):
        x, y, z = vertices[i, 0] - origin[0], vertices[i, 1] - origin[1], vertices[i, 2] - origin[2]
        for k in range(3):
            out[i, k] = x * rot[0, k] + y * rot[1, k] + z * rot[2, k]


@njit(cache=True, nogil=True)
def _raster_band(vc: np.ndarray, faces: np.ndarray, d_cam: np.ndarray, width: int, height: int, fx: float,
                 fy: float, cx: float, cy: float, z_near: float, z_far: float, band: int, bands: int,
                 t_buf: np.ndarray, face_buf: np.ndarray, u_buf: np.ndarray, v_buf: np.ndarray) -> None:
    """The first hit of every pixel ray of rows band * height // bands .. (band + 1) * height // bands: for each
    triangle (vertices ``vc`` in camera_optical, m) in front of ``z_near`` and not wholly beyond ``z_far``, the
    pixels whose centres its projection's bounding box holds (clipped at z_near), each tested by the Moeller-Trumbore
    intersection with its unit ray ``d_cam``; the nearest kept: distance t [m] (inf: none), face (-1: none) and
    barycentric (u, v) of corners 1 and 2, as a ray caster reports them."""
    r0, r1 = band * height // bands, (band + 1) * height // bands
    for p in range(r0 * width, r1 * width):
        t_buf[p] = np.inf
        face_buf[p] = -1
    eps = 1e-9                  # barycentric slack: a ray through a shared edge meets both triangles, never neither
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        za, zb, zc = vc[a, 2], vc[b, 2], vc[c, 2]
        if (za < z_near and zb < z_near and zc < z_near) or (za > z_far and zb > z_far and zc > z_far):
            continue
        umin = vmin = np.inf
        umax = vmax = -np.inf
        for k in range(3):                       # the projected corners in front, and where edges cross z_near
            i, j = faces[f, k], faces[f, (k + 1) % 3]
            zi, zj = vc[i, 2], vc[j, 2]
            if zi >= z_near:
                u, v = fx * vc[i, 0] / zi + cx, fy * vc[i, 1] / zi + cy
                umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
            if (zi >= z_near) != (zj >= z_near):
                s = (z_near - zi) / (zj - zi)
                u = fx * (vc[i, 0] + s * (vc[j, 0] - vc[i, 0])) / z_near + cx
                v = fy * (vc[i, 1] + s * (vc[j, 1] - vc[i, 1])) / z_near + cy
                umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
        if umax < -1.0 or umin > width or vmax < r0 - 1.0 or vmin > r1:
            continue
        c0, c1 = max(0, int(math.ceil(umin - 1e-6))), min(width - 1, int(math.floor(umax + 1e-6)))
        q0, q1 = max(r0, int(math.ceil(vmin - 1e-6))), min(r1 - 1, int(math.floor(vmax + 1e-6)))
        if c0 > c1 or q0 > q1:
            continue
        e1x, e1y, e1z = vc[b, 0] - vc[a, 0], vc[b, 1] - vc[a, 1], vc[b, 2] - vc[a, 2]
        e2x, e2y, e2z = vc[c, 0] - vc[a, 0], vc[c, 1] - vc[a, 1], vc[c, 2] - vc[a, 2]
        tx, ty, tz = -vc[a, 0], -vc[a, 1], -vc[a, 2]           # the ray origin (the camera) minus corner 0
        qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
        tq = e2x * qx + e2y * qy + e2z * qz
        for row in range(q0, q1 + 1):
            for col in range(c0, c1 + 1):
                p = row * width + col
                dx, dy, dz = d_cam[p, 0], d_cam[p, 1], d_cam[p, 2]
                px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
                det = e1x * px + e1y * py + e1z * pz
                if det == 0.0:
                    continue
                inv = 1.0 / det
                u = (tx * px + ty * py + tz * pz) * inv
                if u < -eps or u > 1.0 + eps:
                    continue
                v = (dx * qx + dy * qy + dz * qz) * inv
                if v < -eps or u + v > 1.0 + eps:
                    continue
                t = tq * inv
                if t <= 0.0 or t >= t_buf[p]:
                    continue
                t_buf[p], face_buf[p], u_buf[p], v_buf[p] = t, f, u, v


@njit(cache=True, nogil=True)
def _shade_expose_strided(d_cam: np.ndarray, rot: np.ndarray, origin_m: np.ndarray, t_m: np.ndarray,
                          face: np.ndarray, bu: np.ndarray, bv: np.ndarray, first_i: int, step_i: int, far_m: float,
                          faces: np.ndarray, vertex_normals: np.ndarray, face_normals: np.ndarray,
                          labels: np.ndarray, waves: np.ndarray, first: np.ndarray, c: np.ndarray,
                          response: np.ndarray, key: np.uint64, gamma: np.ndarray, rgb: np.ndarray, depth: np.ndarray,
                          tissue: np.ndarray) -> None:
    """Per pixel: the first hit (distance t [m], face, barycentric u, v; _raster_band) as depth, the shaded
    radiance of the surface point (mesh_render._surface's normal, shading._radiance) and the camera response
    (airway_render._expose's exposure, vignetting, saturation, noise and gamma; ``response`` = exposure,
    vignetting, sensor noise; ``key`` the frame's noise draw) as uint8 RGB."""
    exposure, vignetting, sigma = response[0], response[1], response[2]
    for i in range(first_i, d_cam.shape[0], step_i):
        cx, cy, cz = d_cam[i, 0], d_cam[i, 1], d_cam[i, 2]
        dx = rot[0, 0] * cx + rot[0, 1] * cy + rot[0, 2] * cz
        dy = rot[1, 0] * cx + rot[1, 1] * cy + rot[1, 2] * cz
        dz = rot[2, 0] * cx + rot[2, 1] * cy + rot[2, 2] * cz
        f = face[i]
        t = t_m[i]
        r = g = b = 0.0
        depth[i] = np.nan
        tissue[i] = 0
        if f >= 0 and t * cz <= far_m:
            depth[i] = t * cz
            a0, a1, a2 = faces[f, 0], faces[f, 1], faces[f, 2]
            w1, w2 = bu[i], bv[i]
            w0 = 1.0 - w1 - w2
            back = face_normals[f, 0] * dx + face_normals[f, 1] * dy + face_normals[f, 2] * dz
            nx = w0 * vertex_normals[a0, 0] + w1 * vertex_normals[a1, 0] + w2 * vertex_normals[a2, 0]
            ny = w0 * vertex_normals[a0, 1] + w1 * vertex_normals[a1, 1] + w2 * vertex_normals[a2, 1]
            nz = w0 * vertex_normals[a0, 2] + w1 * vertex_normals[a1, 2] + w2 * vertex_normals[a2, 2]
            norm = (-1.0 if back < 0.0 else 1.0) / max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
            tissue[i] = labels[f]
            r, g, b = _radiance((origin_m[0] + t * dx) * 1e3, (origin_m[1] + t * dy) * 1e3,
                                (origin_m[2] + t * dz) * 1e3, nx * norm, ny * norm, nz * norm, dx, dy, dz,
                                t * 1e3, labels[f] == 2, waves, first, c)
        shade = exposure * ((1.0 - vignetting) + vignetting * cz ** 4)
        for k in range(3):
            v = (r if k == 0 else (g if k == 1 else b)) * shade
            v = 1.0 - math.exp(-1.4 * v)                            # soft sensor saturation
            index = np.uint64(i) * np.uint64(6) + np.uint64(2 * k)
            v = v + sigma * _gauss(key, index) + 1.5 * sigma * math.sqrt(v) * _gauss(key, index + np.uint64(1))
            rgb[i, k] = gamma[int(min(max(v, 0.0), 1.0) * 65535.0 + 0.5)]


class SurfaceRenderer:
    """Frames of one scene's surface (stream_surface) from any camera pose: build once, then ``render(pose)``
    per frame. Thread-safe (each call allocates its own buffers), so frames can be rendered ahead in threads."""

    def __init__(self, scene: Any, width: int, height: int, pitch_mm: float = SURFACE_PITCH_MM):
        self.surface = stream_surface(scene, pitch_mm)
        self.camera = PinholeCamera.from_fov(int(width), int(height), float(scene.params["fov_deg"]))
        self.shading: ShadingParams = pack_shading(scene.params)
        p = scene.params
        self.response = np.array([p["exposure"], p["vignetting"], p["sensor_noise"]], np.float64)
        self._seed = (int(p["seed"]) & 0xFFFFFFFF) << 32 | (int(p["view"]) & 0xFFFFFFFF)
        cam = self.camera
        vv, uu = np.meshgrid(np.arange(cam.height, dtype=np.float32), np.arange(cam.width, dtype=np.float32),
                             indexing="ij")
        d = np.stack([(uu - np.float32(cam.cx)) / np.float32(cam.fx), (vv - np.float32(cam.cy)) / np.float32(cam.fy),
                      np.ones_like(uu)], -1).reshape(-1, 3)
        self.d_cam = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float64)   # airway_render's rays
        mesh = self.surface.mesh
        self._vertices = np.ascontiguousarray(mesh.vertices, np.float64)
        self._faces = np.ascontiguousarray(mesh.faces, np.int64)
        self._normals = np.ascontiguousarray(self.surface.lumen_vertex_normals)
        self._face_normals = np.ascontiguousarray(mesh.face_normals, np.float64)
        self._labels = np.ascontiguousarray(self.surface.labels, np.uint8)

    def noise_key(self, frame: int) -> np.uint64:
        """The sensor noise's stream of frame number ``frame`` of this view (a new draw every frame)."""
        return np.uint64((self._seed * 0x100000001B3 + int(frame) * 0x9E3779B97F4A7C15 + 1) & 0xFFFFFFFFFFFFFFFF)

    def first_hits(self, camera_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Each pixel ray's first hit of the surface from pose ``camera_to_world`` (4x4, m): distance t [m] (inf
        on a miss), face (-1 on a miss) and barycentric (u, v) of corners 1 and 2, row by row."""
        pose = np.asarray(camera_to_world, np.float64).reshape(4, 4)
        rot, origin = np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3])
        vc = np.empty_like(self._vertices)
        _run(_transform_strided, len(vc), (self._vertices,), (rot, origin, vc))
        n, cam = len(self.d_cam), self.camera
        t, face, u, v = np.empty(n), np.empty(n, np.int64), np.empty(n), np.empty(n)
        _run(_raster_band, n, (vc, self._faces, self.d_cam, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy,
                               NEAR_M, FAR_LIMIT_M), (t, face, u, v))
        return t, face, u, v

    def render(self, camera_to_world: np.ndarray, frame: int = 0) -> Frame:
        """The frame seen from ``camera_to_world`` (4x4 camera_optical -> world, metres): rgb, depth z [m] (NaN
        beyond FAR_LIMIT_M), tissue; ``frame`` numbers the sensor noise's draw."""
        pose = np.asarray(camera_to_world, np.float64).reshape(4, 4)
        rot, origin = np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3])
        t, face, u, v = self.first_hits(pose)
        n = len(t)
        rgb, depth, tissue = np.empty((n, 3), np.uint8), np.empty(n, np.float32), np.empty(n, np.uint8)
        s = self.shading
        _run(_shade_expose_strided, n, (self.d_cam, rot, origin, t, face, u, v),
             (FAR_LIMIT_M, self._faces, self._normals, self._face_normals, self._labels, s.waves, s.first,
              s.scalars, self.response, self.noise_key(frame), GAMMA_TABLE, rgb, depth, tissue))
        h, w = self.camera.height, self.camera.width
        return Frame(rgb=rgb.reshape(h, w, 3), depth=depth.reshape(h, w), camera=self.camera,
                     tissue=tissue.reshape(h, w))
