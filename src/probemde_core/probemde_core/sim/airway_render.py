"""The procedural airway's renderer: sphere tracing through the compiled field (airway_field), compiled
shading of the hit points (shading), then the camera's response.

The light sits at the camera (as in an endoscope) with inverse-square falloff; tissue is diffuse with
wet specular highlights, procedural mucosa/vessel/tumour textures and bump-mapped normals; the image
gets vignetting, a per-scene random exposure (so brightness does not reveal absolute depth) and sensor
noise. Everything is deterministic given the scene's seed and view.

It is the airway source's own renderer (``AirwayScene.render``; other sources bring theirs): it reads the
airway's compiled field (traced and shaded in one pass per ray by ``shading.trace_and_shade``) and its
parameters, through the ``AirwayView`` shape below rather than an import of airway.py.
"""
from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

from ..camera import PinholeCamera
from .airway_field import FieldParams
from .frame import Frame
from .shading import pack_shading, trace_and_shade

#: Rays that meet no tissue within this range (metres) get NaN depth.
FAR_LIMIT_M = 0.15

#: Sphere-tracing steps per ray before it counts as a miss, and the step relaxation (< 1: the field is only
#: approximately 1-Lipschitz at rings and bends).
MAX_STEPS = 160
STEP_RELAXATION = 0.8


class AirwayView(Protocol):
    """What the renderer reads of an airway view (sim.airway.AirwayScene)."""

    params: dict[str, Any]
    field: FieldParams
    camera_to_world_mm: np.ndarray

    def camera(self, width: int, height: int) -> PinholeCamera: ...


@torch.no_grad()
def render_views(views: list[AirwayView], width: int, height: int) -> list[Frame]:
    """Render several camera views of one airway in a single batched trace (same geometry, other poses)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    scene = views[0]
    geometry = {k: v for k, v in scene.params.items() if k not in _VIEW_KEYS}
    for other in views[1:]:
        if {k: v for k, v in other.params.items() if k not in _VIEW_KEYS} != geometry:
            raise ValueError("render_views needs views of one airway (same seed and geometry)")
    cam = scene.camera(width, height)
    vv, uu = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32),
                            indexing="ij")
    d_cam = torch.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, torch.ones_like(uu)], -1).reshape(-1, 3)
    d_cam = d_cam / torch.linalg.norm(d_cam, dim=1, keepdim=True)
    poses = torch.stack([torch.as_tensor(v.camera_to_world_mm, dtype=torch.float32) for v in views])
    n_pix = width * height
    dirs = torch.einsum("pc,vwc->vpw", d_cam, poses[:, :3, :3]).reshape(-1, 3)
    origins = poses[:, :3, 3].repeat_interleave(n_pix, 0)
    dz = d_cam[:, 2].repeat(len(views))
    t_mm, hit_np, radiance_np, tissue_np = trace_and_shade(
        scene.field, pack_shading(scene.params), origins.numpy(), dirs.numpy(), (FAR_LIMIT_M * 1e3 / dz).numpy(),
        MAX_STEPS, STEP_RELAXATION)
    t, hit = torch.from_numpy(t_mm).to(torch.float32), torch.from_numpy(hit_np)
    depth = torch.full((len(dirs),), float("nan"))
    depth[hit] = t[hit] * dz[hit] * 1e-3
    radiance, tissue = torch.from_numpy(radiance_np).to(torch.float32), torch.from_numpy(tissue_np)
    frames = []
    for i, view in enumerate(views):
        sl = slice(i * n_pix, (i + 1) * n_pix)
        rgb = _expose(view, radiance[sl].reshape(height, width, 3), d_cam[:, 2].reshape(height, width, 1))
        frames.append(Frame(rgb=rgb, depth=depth[sl].reshape(height, width).numpy().astype(np.float32), camera=cam,
                            tissue=tissue[sl].reshape(height, width).numpy()))
    return frames


#: scene fields that belong to a camera view rather than to the airway
_VIEW_KEYS = ("view", "camera_pose", "exposure", "vignetting", "sensor_noise")


def _expose(view: AirwayView, radiance: torch.Tensor, cos_field: torch.Tensor) -> np.ndarray:
    """Camera response: per-view exposure, vignetting, saturation, sensor noise, gamma -> uint8."""
    prm = view.params
    img = radiance * prm["exposure"]
    img = img * ((1.0 - prm["vignetting"]) + prm["vignetting"] * cos_field ** 4)
    img = 1.0 - torch.exp(-1.4 * img)                       # soft sensor saturation
    g = torch.Generator().manual_seed(int(prm["seed"]) * 7919 + int(prm["view"]) * 104729 + 17)
    sigma = prm["sensor_noise"]
    noise = torch.randn(img.shape, generator=g), torch.randn(img.shape, generator=g)
    img = img + sigma * noise[0] + 1.5 * sigma * img.sqrt() * noise[1]
    img = img.clamp(0.0, 1.0) ** (1.0 / 2.2)
    return (img * 255.0 + 0.5).to(torch.uint8).numpy()
