"""Endoscope rendering of an AirwayScene: sphere tracing through the compiled field (airway_field), then shading.

The light sits at the camera (as in an endoscope) with inverse-square falloff; tissue is diffuse with
wet specular highlights, procedural mucosa/vessel/tumour textures and bump-mapped normals; the image
gets vignetting, a per-scene random exposure (so brightness does not reveal absolute depth) and sensor
noise. Everything is deterministic given the scene's seed and view.

This module owns ``Frame`` and all rendering (``render_frame``, ``render_views``); it reads the scene
only through its public distance field (``AirwayScene.field``, traced by ``airway_field.trace_rays``;
``sdf_mm`` / ``components_mm`` for shading) and never imports scene.py at run time (``AirwayScene.render``
calls ``render_frame``: one direction, no cycle).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from .airway_field import field_normals, trace_rays
from .camera import PinholeCamera

if TYPE_CHECKING:
    from .scene import AirwayScene

#: Rays that meet no tissue within this range (metres) get NaN depth.
FAR_LIMIT_M = 0.15

#: Sphere-tracing steps per ray before it counts as a miss, and the step relaxation (< 1: the field is only
#: approximately 1-Lipschitz at rings and bends).
MAX_STEPS = 160
STEP_RELAXATION = 0.8
REFERENCE_DISTANCE_MM = 10.0


@dataclass
class Frame:
    """One rendered endoscope frame: what the camera sees and the simulation's ground truth."""

    rgb: np.ndarray        # (H, W, 3) uint8
    depth: np.ndarray      # (H, W) float32, z in camera_optical, metres, NaN where invalid
    camera: PinholeCamera
    tissue: np.ndarray     # (H, W) uint8: 0 none, 1 airway wall, 2 tumour


class WaveNoise:
    """Band-limited procedural noise as a sum of random plane waves, with an analytic gradient.

    Cheaper than lattice noise by an order of magnitude in torch (two small matmuls per call), and
    its exact gradient gives bump-mapped normals without extra field evaluations.
    """

    def __init__(self, seed: int, frequency: float, waves: int = 12, anisotropy=(1.0, 1.0, 1.0)):
        g = torch.Generator().manual_seed(int(seed) & 0x7FFFFFFF)
        k = torch.randn(waves, 3, generator=g)
        k = k / torch.linalg.norm(k, dim=1, keepdim=True) * torch.tensor(anisotropy)
        scale = frequency * (2.0 ** torch.linspace(0.0, 2.0, waves))    # three octaves of wavelengths
        self.k = (k * scale[:, None]).T.contiguous()                      # (3, W)
        self.phase = torch.rand(waves, generator=g) * 2 * math.pi
        amp = 1.0 / scale
        self.amp = amp / amp.sum()

    def __call__(self, p: torch.Tensor) -> torch.Tensor:
        """Noise in [0, 1] at points (N, 3)."""
        return 0.5 + 0.5 * torch.sin(p @ self.k + self.phase) @ self.amp

    def gradient(self, p: torch.Tensor) -> torch.Tensor:
        """d noise / d p at points (N, 3)."""
        return (0.5 * torch.cos(p @ self.k + self.phase) * self.amp) @ self.k.T


def _bump(n: torch.Tensor, p: torch.Tensor, noise: WaveNoise, strength: float) -> torch.Tensor:
    """Perturb normals by the tangential gradient of a noise height field (fine mucosal relief)."""
    grad = noise.gradient(p)
    tangential = grad - (grad * n).sum(1, keepdim=True) * n
    out = n - strength * tangential
    return out / torch.linalg.norm(out, dim=1, keepdim=True).clamp_min(1e-9)


def _albedo(scene: AirwayScene, p: torch.Tensor, is_tumour: torch.Tensor) -> torch.Tensor:
    """Procedural tissue colour (linear RGB) at world points (N, 3) in mm."""
    prm = scene.params
    seed = int(prm["noise_seed"])
    contrast = prm["texture_contrast"]
    mucosa = torch.tensor(prm["mucosa_rgb"], dtype=torch.float32)
    tumour = torch.tensor(prm["tumour_rgb"], dtype=torch.float32)
    mottle = WaveNoise(seed, 0.3)(p)[:, None]
    colour = mucosa * (1.0 + contrast * 0.9 * (mottle - 0.5))
    # submucosal vessels: thin ridges of a noise field, darker and redder
    ridge = 1.0 - (2.0 * WaveNoise(seed + 7, 0.15, 16, (1.0, 1.0, 0.5))(p) - 1.0).abs()
    vessel = torch.clamp((ridge - 0.9) / 0.06, 0.0, 1.0) * prm["vessel_density"] * contrast
    colour = colour * (1.0 - 0.55 * vessel[:, None]) + torch.tensor([0.35, 0.02, 0.04]) * 0.55 * vessel[:, None]
    # cartilage rings show through as paler bands
    ring = (0.5 + 0.5 * torch.cos(2 * math.pi * p[:, 2] / prm["ring_pitch_mm"])) ** prm["ring_sharpness"]
    colour = colour + 0.12 * contrast * ring[:, None] * torch.tensor([1.0, 0.8, 0.75])
    tum = tumour * (1.0 + contrast * 1.2 * (WaveNoise(seed + 13, 0.6)(p)[:, None] - 0.5))
    blotch = torch.clamp((WaveNoise(seed + 29, 0.25)(p) - 0.55) / 0.2, 0.0, 1.0)[:, None]
    tum = tum * (1.0 - 0.3 * blotch) + torch.tensor([0.7, 0.25, 0.25]) * 0.3 * blotch
    return torch.where(is_tumour[:, None], tum, colour).clamp(0.0, 1.0)


def render_frame(scene: AirwayScene, width: int, height: int) -> Frame:
    """Render ``scene``'s endoscope image and ground-truth depth (z in camera_optical, metres) at width x height."""
    return render_views([scene], width, height)[0]


@torch.no_grad()
def render_views(views: list[AirwayScene], width: int, height: int) -> list[Frame]:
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
    t, hit = trace_rays(scene.field, origins.numpy(), dirs.numpy(), (FAR_LIMIT_M * 1e3 / dz).numpy(), MAX_STEPS,
                        STEP_RELAXATION)
    t, hit = torch.from_numpy(t).to(torch.float32), torch.from_numpy(hit)

    depth = torch.full((len(dirs),), float("nan"))
    depth[hit] = t[hit] * dz[hit] * 1e-3
    tissue = torch.zeros(len(dirs), dtype=torch.uint8)
    radiance = torch.zeros(len(dirs), 3)
    if hit.any():
        radiance[hit], tissue[hit] = _shade(scene, origins[hit] + dirs[hit] * t[hit, None], dirs[hit], t[hit])
    frames = []
    for i, view in enumerate(views):
        sl = slice(i * n_pix, (i + 1) * n_pix)
        rgb = _expose(view, radiance[sl].reshape(height, width, 3), d_cam[:, 2].reshape(height, width, 1))
        frames.append(Frame(rgb=rgb, depth=depth[sl].reshape(height, width).numpy().astype(np.float32), camera=cam,
                            tissue=tissue[sl].reshape(height, width).numpy()))
    return frames


#: scene fields that belong to a camera view rather than to the airway
_VIEW_KEYS = ("view", "camera_pose", "exposure", "vignetting", "sensor_noise")


def _shade(scene: AirwayScene, p: torch.Tensor, dirs: torch.Tensor,
           dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Linear radiance (N, 3) and tissue class (N,) at surface points lit from the camera."""
    prm = scene.params
    wall, tum = scene.components_mm(p)
    is_tumour = tum < wall
    n = torch.from_numpy(field_normals(scene.field, p.numpy())).to(torch.float32)
    n = _bump(n, p, WaveNoise(int(prm["noise_seed"]) + 3, 1.6, 16), strength=0.9)
    cos = (n * -dirs).sum(1).clamp_min(0.0)
    albedo = _albedo(scene, p, is_tumour)
    falloff = (REFERENCE_DISTANCE_MM / dist.clamp_min(1.0)) ** 2
    spec = prm["specular"] * cos ** prm["shininess"]
    shade = albedo * (0.92 * cos[:, None] + 0.06) + spec[:, None] * torch.tensor([1.0, 0.97, 0.92])
    return shade * falloff[:, None], torch.where(is_tumour, 2, 1).to(torch.uint8)


def _expose(view: AirwayScene, radiance: torch.Tensor, cos_field: torch.Tensor) -> np.ndarray:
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
