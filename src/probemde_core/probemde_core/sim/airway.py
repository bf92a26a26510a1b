"""Procedural airway scenes: a curved trachea with cartilage rings, a flat posterior membranous wall,
tumour surrogates that can obstruct the lumen, and a carina, as a signed distance field.

A scene is a small dict of numbers (geometry from ``seed``, camera pose from ``(seed, view)``), so every
node rebuilds the same world from its JSON. Geometry is evaluated in a world frame in millimetres
(airway axis roughly along +z); the public API speaks metres in ``camera_optical``, and ``sdf_mm`` /
``components_mm`` expose the world-frame field for renderers. It is the default scene source (kind
``airway``, sim.scene); its renderer is airway_render.py.
"""
from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import torch

from .airway_field import FieldParams, field_components, field_sdf, pack_field
from ..camera import DEFAULT_FOV_DEG
from ..errors import SceneError
from .airway_render import render_views as _render_views
from .frame import Frame
from .scene import SeededView, scene_source
from .view_path import PATH_STEP_M, ViewPath, path_along
from ..validation import MAX_SEED, check_int, check_number_fields, shown
from ..validation import is_number as _is_number       # JSON's numbers: finite, a bool is not one

SCENE_VERSION = 1
MM = 1e-3


def _as_array(q: torch.Tensor | np.ndarray) -> np.ndarray:
    """Points as a float64 array (the compiled field's input)."""
    return q.detach().to("cpu", torch.float64).numpy() if isinstance(q, torch.Tensor) else np.asarray(q, np.float64)


def _like(values: np.ndarray, q: torch.Tensor) -> torch.Tensor:
    """Field values back as float32 tensors on ``q``'s device (what the renderer's shading computes in)."""
    return torch.from_numpy(values).to(q.device, torch.float32)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    c, s, C = math.cos(angle), math.sin(angle), 1.0 - math.cos(angle)
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


#: Fields of a scene description that are one finite number, with the range it may take (wide around what
#: ``from_seed`` draws: a scene no airway has is refused before it reaches the renderer or the arm's contact model),
#: and those that are a list of n of them, with one range per entry (the others -- ranges, bend, tumours, camera
#: pose -- are checked on their own). Angles are in radians.
_ANGLE = (-4 * math.pi, 4 * math.pi)
_SCALARS: dict[str, tuple[float, float]] = {
    "taper": (0.0, 0.5), "ring_sharpness": (0.1, 20.0), "posterior_angle": _ANGLE, "carina_angle": _ANGLE,
    "carina_spread": (0.0, math.pi / 2), "branch_radius": (0.1, 1.0), "branch_length_mm": (0.0, 100.0),
    "texture_contrast": (0.0, 2.0), "vessel_density": (0.0, 1.0), "specular": (0.0, 2.0), "shininess": (1.0, 500.0),
    "vignetting": (0.0, 1.0), "sensor_noise": (0.0, 0.5)}
_UNIT = (0.0, 1.0)
_VECTORS: dict[str, tuple[tuple[float, float], ...]] = {
    "radius_wave": ((0.0, 0.5), (1.0, 1000.0), _ANGLE), "mucosa_rgb": (_UNIT,) * 3, "tumour_rgb": (_UNIT,) * 3}
#: bend rows: amplitude [mm], wavelength [mm], phase [rad] (for x and y); the bound of every tumour number
_BEND = ((-100.0, 100.0), (1.0, 10000.0), _ANGLE)
_TUMOUR_BOUND = 1000.0


def _is_grid(v: Any, rows: int, cols: int) -> bool:
    """A list of ``rows`` lists of ``cols`` finite numbers (a JSON matrix)."""
    return isinstance(v, list) and len(v) == rows and all(
        isinstance(r, list) and len(r) == cols and all(_is_number(x) for x in r) for r in v)


@scene_source
class AirwayScene(SeededView):
    """A deterministic procedural airway with an endoscope camera inside it."""

    kind = "airway"

    # keys every scene dict must hold, with their plausible ranges (checked by from_dict)
    _RANGES: dict[str, tuple[float, float]] = {
        "radius_mm": (3.0, 15.0), "length_mm": (30.0, 200.0), "ring_pitch_mm": (1.0, 10.0),
        "ring_height_mm": (0.0, 2.0), "posterior_fraction": (0.3, 1.0), "fov_deg": (20.0, 140.0),
        "exposure": (0.05, 20.0),
    }

    def __init__(self, params: dict[str, Any]):
        self.params = p = {"kind": self.kind, **{k: v for k, v in params.items() if k != "kind"}}
        self._bend = np.asarray(p["bend"], dtype=np.float64)           # (2, 3): amplitude, wavelength, phase for x, y
        self._tumours = np.asarray(p["tumours"], dtype=np.float64).reshape(-1, 15)
        self._pose = np.asarray(p["camera_pose"], dtype=np.float64).reshape(4, 4)   # camera_optical -> world (mm)
        self._branch_axes = self._carina_axes()
        self._precompute()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_seed(cls, seed: int, view: int = 0, fov_deg: float = DEFAULT_FOV_DEG) -> "AirwayScene":
        """Geometry from ``seed``; camera pose from ``(seed, view)`` so views of one airway share it."""
        if not (0 <= int(seed) <= MAX_SEED and 0 <= int(view) <= MAX_SEED):
            raise SceneError(f"seed and view must be non-negative integers up to {MAX_SEED}, got seed={shown(seed)} "
                             f"view={shown(view)}")
        g = np.random.default_rng([int(seed), 0x5EED])
        radius = g.uniform(6.0, 11.0)
        length = g.uniform(70.0, 110.0)
        bend = np.stack([g.uniform(0.0, 0.45 * radius, 2), g.uniform(90.0, 220.0, 2), g.uniform(0, 2 * np.pi, 2)])
        n_tumours = int(g.choice([1, 1, 2, 2, 3]))
        tumours = []
        for i in range(n_tumours):
            z = g.uniform(28.0, length - 8.0) if i else g.uniform(26.0, 55.0)
            r = radius * (g.uniform(0.5, 1.0) if i == 0 else g.uniform(0.25, 0.6))
            theta = g.uniform(0, 2 * np.pi)
            stretch = g.uniform([0.8, 0.8, 0.9], [1.25, 1.25, 1.8])
            bumps = g.normal(0, 1, 8)
            tumours.append([z, theta, r, g.uniform(0.1, 0.4), *stretch, *bumps[:4] * 0.09, *bumps[4:] * np.pi])
        params: dict[str, Any] = {
            "version": SCENE_VERSION, "seed": int(seed), "view": int(view), "fov_deg": float(fov_deg),
            "radius_mm": radius, "length_mm": length, "bend": bend.tolist(),
            "radius_wave": [g.uniform(0.0, 0.08), g.uniform(40.0, 90.0), g.uniform(0, 2 * np.pi)],
            "taper": g.uniform(0.0, 0.15),
            "ring_pitch_mm": g.uniform(3.2, 5.0), "ring_height_mm": g.uniform(0.15, 0.5),
            "ring_sharpness": g.uniform(1.5, 3.5),
            "posterior_angle": g.uniform(0, 2 * np.pi), "posterior_fraction": g.uniform(0.62, 0.85),
            "carina_angle": g.uniform(0, 2 * np.pi), "carina_spread": g.uniform(0.45, 0.75),
            "branch_radius": g.uniform(0.55, 0.75), "branch_length_mm": g.uniform(12.0, 28.0),
            "tumours": [[float(v) for v in t] for t in tumours],
            # appearance
            "mucosa_rgb": [g.uniform(0.72, 0.9), g.uniform(0.28, 0.42), g.uniform(0.25, 0.36)],
            "tumour_rgb": [g.uniform(0.82, 0.95), g.uniform(0.52, 0.68), g.uniform(0.42, 0.58)],
            "texture_contrast": g.uniform(0.15, 1.0), "vessel_density": g.uniform(0.0, 1.0),
            "specular": g.uniform(0.25, 0.9), "shininess": g.uniform(15.0, 90.0),
            "noise_seed": int(g.integers(0, 2**31 - 1)),
        }
        scene = cls({**params, "camera_pose": np.eye(4).tolist(), "exposure": 1.0,
                     "vignetting": 0.0, "sensor_noise": 0.0})
        v = np.random.default_rng([int(seed), int(view), 0xCA11])
        params["camera_pose"] = scene._sample_pose(v).tolist()
        # exposure is drawn independently of geometry: brightness must not give away absolute depth
        params["exposure"] = float(np.exp(v.normal(0.0, 0.45)))
        params["vignetting"] = float(v.uniform(0.3, 0.9))
        params["sensor_noise"] = float(v.uniform(0.004, 0.02))
        return cls(params)

    def _sample_pose(self, g: np.random.Generator) -> np.ndarray:
        """A camera inside the lumen, offset from the axis and tilted, looking roughly down the airway."""
        R = self.params["radius_mm"]
        for _ in range(200):
            z0 = g.uniform(2.0, 22.0)
            c0 = self._centerline_np(np.array([z0]))[0]
            ang, off = g.uniform(0, 2 * np.pi), g.uniform(0.0, 0.42) * R
            pos = np.array([c0[0] + off * math.cos(ang), c0[1] + off * math.sin(ang), z0])
            tangent = self._centerline_np(np.array([z0 + 1.0]))[0] - c0
            tangent = np.array([tangent[0], tangent[1], 1.0])
            tangent /= np.linalg.norm(tangent)
            tilt, tilt_dir = g.uniform(0.0, math.radians(22.0)), g.uniform(0, 2 * np.pi)
            side = np.cross(tangent, [math.cos(tilt_dir), math.sin(tilt_dir), 0.0])
            fwd = _rotation(side, tilt) @ tangent
            up_hint = np.array([math.cos(g.uniform(0, 2 * np.pi)), math.sin(g.uniform(0, 2 * np.pi)), 0.0])
            x = np.cross(up_hint, fwd)
            x /= np.linalg.norm(x)
            y = np.cross(fwd, x)
            pose = np.eye(4)
            pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, fwd, pos
            clearance = float(self.sdf_mm(torch.tensor(pos[None], dtype=torch.float32))[0])
            if clearance > 1.5:
                return pose
        raise SceneError(f"could not place a camera in scene seed {self.params['seed']}")

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """A plain-JSON description from which ``from_dict`` rebuilds the identical scene."""
        return json.loads(json.dumps(self.params))

    def to_json(self) -> str:
        return json.dumps(self.params, separators=(",", ":"))

    @classmethod
    def from_dict(cls, d: Any) -> "AirwayScene":
        """Rebuild a scene; raise SceneError naming the first missing or out-of-range field."""
        if not isinstance(d, dict):
            raise SceneError("scene description must be a JSON object")
        if d.get("kind", cls.kind) != cls.kind:
            raise SceneError(f"scene description of kind {shown(d.get('kind'))} is not an airway's")
        if d.get("version") != SCENE_VERSION:
            raise SceneError(f"scene description version {shown(d.get('version'))} is not {SCENE_VERSION}")
        required = ("seed", "view", "bend", "radius_wave", "taper", "ring_sharpness", "posterior_angle",
                    "carina_angle", "carina_spread", "branch_radius", "branch_length_mm", "tumours",
                    "mucosa_rgb", "tumour_rgb", "texture_contrast", "vessel_density", "specular", "shininess",
                    "noise_seed", "camera_pose", "vignetting", "sensor_noise", *cls._RANGES)
        missing = [k for k in required if k not in d]
        if missing:
            raise SceneError(f"scene description lacks {', '.join(missing)}")
        for key, (lo, hi) in cls._RANGES.items():
            v = d[key]
            if not _is_number(v) or not lo <= v <= hi:
                raise SceneError(f"scene field '{key}'={shown(v)} is outside [{lo}, {hi}]")
        for key in ("seed", "view", "noise_seed"):
            check_int(d[key], f"scene field '{key}'", 0, MAX_SEED, error=SceneError)
        check_number_fields(d, _SCALARS, _VECTORS, SceneError)
        try:
            if not _is_grid(d["bend"], 3, 2) or not all(
                    lo <= x <= hi for row, (lo, hi) in zip(d["bend"], _BEND) for x in row):
                raise ValueError("bend must be 3 rows of 2 finite numbers: amplitudes in [-100, 100] mm, "
                                 "wavelengths in [1, 10000] mm, phases within +-4 pi rad")
            if not isinstance(d["tumours"], list) or any(
                    not _is_grid([t], 1, 15) or max(abs(x) for x in t) > _TUMOUR_BOUND for t in d["tumours"]):
                raise ValueError(f"each tumour needs 15 finite numbers within +-{_TUMOUR_BOUND:g}")
            if not _is_grid(d["camera_pose"], 4, 4):
                raise ValueError("camera_pose must be a 4x4 rigid transform of finite numbers")
            pose = np.asarray(d["camera_pose"], float)
            if not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6) or \
                    not np.array_equal(pose[3], [0.0, 0.0, 0.0, 1.0]):
                raise ValueError("camera_pose must be a 4x4 rigid transform")
            extent = d["length_mm"] + d["radius_mm"]
            if np.abs(pose[:3, 3]).max() > extent:
                raise ValueError(f"camera_pose translation {pose[:3, 3].round(3).tolist()} mm lies outside the "
                                 f"scene (+-{extent:.1f} mm)")
        except (ValueError, TypeError) as exc:
            raise SceneError(f"malformed scene description: {exc}") from None
        return cls(dict(d))

    @classmethod
    def from_json(cls, text: str) -> "AirwayScene":
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise SceneError(f"scene description is not valid JSON: {exc}") from None

    # ------------------------------------------------------------------ geometry
    @property
    def camera_to_world_mm(self) -> np.ndarray:
        """4x4 pose of camera_optical in the world frame (translation in millimetres)."""
        return self._pose.copy()

    def render(self, width: int, height: int) -> Frame:
        """The endoscope frame (rgb, depth in metres with NaN where invalid, camera) at width x height."""
        return _render_views([self], width, height)[0]

    @classmethod
    def render_views(cls, views: list["AirwayScene"], width: int, height: int) -> list[Frame]:
        """Several camera views of one airway in a single batched trace (same geometry, other poses)."""
        return _render_views(views, width, height)

    def view_path(self) -> ViewPath:
        """The camera's path down the lumen from this view (view_path.py; metres, world frame): along the bent
        centreline towards the carina, until the camera would come within 1.5 mm of tissue (a tumour, the end)."""
        z = np.arange(self._pose[2, 3] - 5.0, self.params["length_mm"], PATH_STEP_M / MM)
        centre = np.column_stack([self._centerline_np(z), z]) * MM
        start = self._pose.copy()
        start[:3, 3] *= MM
        return path_along(centre, start, lambda p: field_sdf(self._field, p / MM) * MM)

    def at_pose(self, camera_to_world_m: np.ndarray) -> "AirwayScene":
        """The same airway and look seen from another camera pose (4x4 camera_optical -> world, metres)."""
        pose = np.array(camera_to_world_m, np.float64).reshape(4, 4)
        pose[:3, 3] /= MM
        return AirwayScene({**self.params, "camera_pose": pose.tolist()})

    def _centerline_np(self, z: np.ndarray) -> np.ndarray:
        a, lam, ph = self._bend
        cx = a[0] * (np.sin(2 * np.pi * z / lam[0] + ph[0]) - np.sin(ph[0]))
        cy = a[1] * (np.sin(2 * np.pi * z / lam[1] + ph[1]) - np.sin(ph[1]))
        return np.stack([cx, cy], axis=-1)

    def _carina_axes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Start and end points (mm) of the two closed main-bronchus stubs beyond the carina."""
        p = self.params
        L, R = p["length_mm"], p["radius_mm"]
        c = self._centerline_np(np.array([L]))[0]
        start = np.array([c[0], c[1], L - 0.6 * R])
        out = []
        for sign in (1.0, -1.0):
            a = p["carina_angle"]
            d = np.array([sign * math.sin(p["carina_spread"]) * math.cos(a),
                          sign * math.sin(p["carina_spread"]) * math.sin(a), math.cos(p["carina_spread"])])
            out.append((start, start + d * p["branch_length_mm"]))
        return out

    def _precompute(self) -> None:
        """Constants of the distance field as arrays for the compiled field (airway_field)."""
        p = self.params
        t = self._tumours
        cl = self._centerline_np(t[:, 0]) if len(t) else np.zeros((0, 2))
        dist_axis = p["radius_mm"] - t[:, 2] + 2.0 * t[:, 2] * t[:, 3]   # column 3 = share of the diameter inside
        centres = np.stack([cl[:, 0] + dist_axis * np.cos(t[:, 1]), cl[:, 1] + dist_axis * np.sin(t[:, 1]), t[:, 0]],
                           1) if len(t) else np.zeros((0, 3))
        self._field = pack_field(p, self._bend, self._branch_axes, t, centres)

    def components_mm(self, q: torch.Tensor | np.ndarray) -> tuple[torch.Tensor | np.ndarray,
                                                                   torch.Tensor | np.ndarray]:
        """Free-space distance (mm) to the airway wall and to the nearest tumour, for world points (N, 3) in mm
        (float32 tensors for a tensor, float64 arrays for an array)."""
        wall, tumour = field_components(self._field, _as_array(q))
        return (_like(wall, q), _like(tumour, q)) if isinstance(q, torch.Tensor) else (wall, tumour)

    def sdf_mm(self, q: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
        """Signed distance (mm, positive in the lumen) to any tissue, for world points (N, 3) in mm."""
        d = field_sdf(self._field, _as_array(q))
        return _like(d, q) if isinstance(q, torch.Tensor) else d

    @property
    def field(self) -> FieldParams:
        """The compiled distance field's constants (airway_field.trace_rays / field_sdf take them)."""
        return self._field

    def signed_distance(self, points: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Distance (metres) from points (N, 3) in camera_optical to tissue: positive in the lumen.

        It is a bound-respecting approximation (|gradient| <= ~1), exact enough for contact queries.
        """
        pts = _as_array(points)
        world = pts.reshape(-1, 3) * 1e3 @ self._pose[:3, :3].T + self._pose[:3, 3]
        d = (field_sdf(self._field, world) * MM).reshape(pts.shape[:-1])
        if not isinstance(points, torch.Tensor):
            return d
        return torch.from_numpy(d).to(points.dtype if points.is_floating_point() else torch.float64)
