"""The mesh airway's renderer: Embree ray casting of the camera's pixel rays (first hit), smooth normals from the
hit's barycentric coordinates, the procedural airway's shading at the surface point (shading.shade_surface_points:
light at the camera, mucosa / vessel / tumour textures of the world position, bump map) and its camera response
(airway_render._expose), so both sources look alike.
"""
from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np
import torch
from numba import njit

from ..camera import PinholeCamera
from .airway_render import FAR_LIMIT_M, _expose
from .frame import Frame
from .mesh import AirwayMesh
from .shading import ShadingParams, shade_surface_points

__all__ = ["render_mesh_view", "pixel_rays", "cast_rays", "FAR_LIMIT_M"]


class MeshView(Protocol):
    """What the renderer reads of a mesh scene (sim.mesh_scene.MeshScene)."""

    params: dict[str, Any]
    airway_mesh: AirwayMesh
    shading: ShadingParams
    camera_to_world: np.ndarray          # 4x4, metres

    def camera(self, width: int, height: int) -> PinholeCamera: ...


def pixel_rays(cam: PinholeCamera) -> np.ndarray:
    """(H * W, 3) unit rays in camera_optical through the pixel centres, row by row (airway_render's rays)."""
    vv, uu = torch.meshgrid(torch.arange(cam.height, dtype=torch.float32),
                            torch.arange(cam.width, dtype=torch.float32), indexing="ij")
    d = torch.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, torch.ones_like(uu)], -1).reshape(-1, 3)
    return (d / torch.linalg.norm(d, dim=1, keepdim=True)).numpy().astype(np.float64)


def cast_rays(mesh: AirwayMesh, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                                np.ndarray]:
    """First hits of rays ``origin`` (3,) + t * unit ``dirs`` (N, 3) (world, metres): t [m] (inf on a miss), face
    index (-1 on a miss) and barycentric (u, v) of the hit (corners 1 and 2)."""
    wrap = mesh.intersector._scene                 # trimesh's Embree scene: shifted and scaled for precision
    origins = np.broadcast_to(np.asarray(origin, np.float64), dirs.shape)
    hit = wrap.run(origins, dirs, output=1)
    face = np.asarray(hit["primID"], np.int64)
    t = np.where(face >= 0, np.asarray(hit["tfar"], np.float64) / wrap.scale, np.inf)
    return t, face, np.asarray(hit["u"], np.float64), np.asarray(hit["v"], np.float64)


@njit(cache=True)
def _surface(origin: np.ndarray, dirs: np.ndarray, t: np.ndarray, face: np.ndarray, u: np.ndarray, v: np.ndarray,
             faces: np.ndarray, vertex_normals: np.ndarray, face_normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hit points (N, 3) [mm] and unit shading normals (N, 3): the lumen vertex normals interpolated at the hits'
    barycentric coordinates, turned to the camera's side where it sees a face from the tissue side (a face turned
    the wrong way, an open mesh; the face normals point into tissue, so away from a camera in the lumen)."""
    n = len(t)
    points, normals = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        f = face[i]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        w0, w1, w2 = 1.0 - u[i] - v[i], u[i], v[i]
        back = face_normals[f, 0] * dirs[i, 0] + face_normals[f, 1] * dirs[i, 1] + face_normals[f, 2] * dirs[i, 2]
        sign = -1.0 if back < 0.0 else 1.0
        nx = w0 * vertex_normals[a, 0] + w1 * vertex_normals[b, 0] + w2 * vertex_normals[c, 0]
        ny = w0 * vertex_normals[a, 1] + w1 * vertex_normals[b, 1] + w2 * vertex_normals[c, 1]
        nz = w0 * vertex_normals[a, 2] + w1 * vertex_normals[b, 2] + w2 * vertex_normals[c, 2]
        norm = sign / max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        normals[i, 0], normals[i, 1], normals[i, 2] = nx * norm, ny * norm, nz * norm
        for k in range(3):
            points[i, k] = (origin[k] + t[i] * dirs[i, k]) * 1e3
    return points, normals


@torch.no_grad()
def render_mesh_view(view: MeshView, width: int, height: int) -> Frame:
    """The endoscope frame (rgb, depth z in camera_optical [m] with NaN where no surface lies within FAR_LIMIT_M,
    tissue class) of a mesh scene at width x height."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    cam = view.camera(width, height)
    d_cam = pixel_rays(cam)
    pose = view.camera_to_world
    dirs = d_cam @ pose[:3, :3].T
    am = view.airway_mesh
    t, face, u, v = cast_rays(am, pose[:3, 3], dirs)
    hit = np.isfinite(t) & (t * d_cam[:, 2] <= FAR_LIMIT_M)
    depth = np.full(len(dirs), np.nan, np.float32)
    depth[hit] = t[hit] * d_cam[hit, 2]
    f, th, dh = face[hit], t[hit], dirs[hit]
    points_mm, n = _surface(pose[:3, 3], dh, th, f, u[hit], v[hit], am.mesh.faces.view(np.ndarray),
                            am.lumen_vertex_normals, am.mesh.face_normals.view(np.ndarray))
    tissue = np.zeros(len(dirs), np.uint8)
    tissue[hit] = am.labels[f]
    radiance = np.zeros((len(dirs), 3))
    radiance[hit] = shade_surface_points(view.shading, points_mm, n, dh, th * 1e3, tissue[hit])
    rgb = _expose(view, torch.from_numpy(radiance).to(torch.float32).reshape(height, width, 3),
                  torch.from_numpy(d_cam[:, 2]).to(torch.float32).reshape(height, width, 1))
    return Frame(rgb=rgb, depth=depth.reshape(height, width), camera=cam, tissue=tissue.reshape(height, width))
