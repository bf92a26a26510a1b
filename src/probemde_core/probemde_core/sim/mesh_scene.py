"""Mesh airway scenes (kind ``mesh``): a camera view inside a triangle-mesh airway (a CT segmentation as STL, OBJ
or PLY), rendered by ray casting (mesh_render.py) with the procedural airway's look, touched through the mesh's
exact signed distance.

The description names the mesh file and its content hash (a scene is refused if the file changed), the units and
frame it was read in, the camera pose (camera_optical to world RAS, metres) and the appearance, so every node
rebuilds the identical view. ``from_mesh`` places the camera along the lumen's centreline (centreline.py) with
the procedural scenes' randomisation; ``from_seed`` uses the shipped branching airway (sample_meshes.py).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..camera import DEFAULT_FOV_DEG, PinholeCamera
from ..errors import SceneError
from ..validation import MAX_SEED, check_int, check_number_fields, shown
from ..validation import is_number as _is_number
from .airway import _rotation
from .centreline import lumen_graph, waypoints_from_file
from .frame import Frame
from .mesh import FRAMES, UNITS, AirwayMesh, file_sha256, load_airway_mesh
from .mesh_render import cast_rays, pixel_rays, render_mesh_view
from .scene import SeededView, scene_source
from .shading import ShadingParams, pack_shading
from .view_path import ViewPath, path_along

__all__ = ["MeshScene", "MESH_SCENE_VERSION", "BRANCHING_MESH_PATH", "SAMPLE_PREFIX", "CAMERA_CLEARANCE_M"]

MESH_SCENE_VERSION = 1
#: the shipped branching airway (binary PLY, mm, RAS; made by sample_meshes.py)
BRANCHING_MESH_PATH = Path(__file__).with_name("meshes") / "branching_airway.ply"
#: descriptions name the shipped sample meshes by this prefix and their file name (machine-independent)
SAMPLE_PREFIX = "sample:"
#: the camera keeps at least this distance from the wall when placed [m]
CAMERA_CLEARANCE_M = 1.5e-3
#: the largest offset of the camera from the centreline, as a share of the lumen radius, and its tilt [rad]
MAX_OFFSET = 0.42
#: cameras on the centreline are placed where at least this much lumen lies ahead [m]
MIN_LUMEN_AHEAD_M = 0.02
#: a view sees out through a hole in the surface when more than this share of its rays meets no face at all
#: (inside a closed surface every ray meets one: none may escape); checked on a HOLE_CHECK_PX square grid of its
#: pixel rays
MAX_ESCAPING_RAYS = 0.0
HOLE_CHECK_PX = 32
MAX_TILT = math.radians(22.0)
#: a moving camera's path follows the voxel skeleton averaged over this length [m] (its steps and jogs smoothed)
MESH_PATH_SMOOTHING_M = 8e-3
_UNIT = (0.0, 1.0)
_SCALARS: dict[str, tuple[float, float]] = {
    "fov_deg": (20.0, 140.0), "exposure": (0.05, 20.0), "vignetting": (0.0, 1.0), "sensor_noise": (0.0, 0.5),
    "texture_contrast": (0.0, 2.0), "vessel_density": (0.0, 1.0), "specular": (0.0, 2.0), "shininess": (1.0, 500.0),
    "ring_pitch_mm": (1.0, 10.0), "ring_sharpness": (0.1, 20.0)}
_VECTORS = {"mucosa_rgb": (_UNIT,) * 3, "tumour_rgb": (_UNIT,) * 3}


def _mesh_file(name: str) -> Path:
    """The file a description's ``mesh`` names (a shipped sample by SAMPLE_PREFIX, else a path)."""
    if name.startswith(SAMPLE_PREFIX):
        return BRANCHING_MESH_PATH.parent / name[len(SAMPLE_PREFIX):]
    return Path(name)


def _mesh_name(path: str | Path) -> str:
    p = Path(path).expanduser().resolve()
    return SAMPLE_PREFIX + p.name if p.parent == BRANCHING_MESH_PATH.parent.resolve() else str(p)


def _appearance(seed: int) -> dict[str, Any]:
    """Tissue look from ``seed``, drawn from the procedural airways' distributions (AirwayScene.from_seed)."""
    g = np.random.default_rng([int(seed), 0x3E5])
    return {"mucosa_rgb": [g.uniform(0.72, 0.9), g.uniform(0.28, 0.42), g.uniform(0.25, 0.36)],
            "tumour_rgb": [g.uniform(0.82, 0.95), g.uniform(0.52, 0.68), g.uniform(0.42, 0.58)],
            "texture_contrast": g.uniform(0.15, 1.0), "vessel_density": g.uniform(0.0, 1.0),
            "specular": g.uniform(0.25, 0.9), "shininess": g.uniform(15.0, 90.0),
            "ring_pitch_mm": g.uniform(3.2, 5.0), "ring_sharpness": g.uniform(1.5, 3.5),
            "noise_seed": int(g.integers(0, 2**31 - 1))}


@scene_source
class MeshScene(SeededView):
    """A camera view inside a triangle-mesh airway."""

    kind = "mesh"

    def __init__(self, params: dict[str, Any], mesh: AirwayMesh):
        self.params = {"kind": self.kind, **{k: v for k, v in params.items() if k != "kind"}}
        self.airway_mesh = mesh
        self.camera_to_world = np.asarray(self.params["camera_pose"], np.float64).reshape(4, 4)
        self.shading: ShadingParams = pack_shading(self.params)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mesh(cls, path: str | Path, seed: int = 0, view: int = 0, units: str = "mm", frame: str = "LPS",
                  fov_deg: float = DEFAULT_FOV_DEG, tumour_path: str | Path | None = None,
                  waypoints: str | Path | None = None) -> "MeshScene":
        """View ``view`` of the airway in ``path``: a camera near the centreline (or a waypoint of the file
        ``waypoints``), offset, tilted and rolled at random from ``(seed, view)``, the look from ``seed``."""
        check_int(seed, "seed", 0, MAX_SEED, error=SceneError)
        check_int(view, "view", 0, MAX_SEED, error=SceneError)
        mesh = load_airway_mesh(path, units, frame, tumour_path)
        params: dict[str, Any] = {
            "version": MESH_SCENE_VERSION, "mesh": _mesh_name(path), "sha256": file_sha256(path),
            "tumour_mesh": None if tumour_path is None else str(Path(tumour_path).expanduser().resolve()),
            "tumour_sha256": None if tumour_path is None else file_sha256(tumour_path),
            "units": units, "frame": frame, "seed": int(seed), "view": int(view), "fov_deg": float(fov_deg),
            **_appearance(seed)}
        g = np.random.default_rng([int(seed), int(view), 0xCA11])
        params["camera_pose"] = _sample_pose(mesh, g, waypoints, float(fov_deg)).tolist()
        params["exposure"] = float(np.exp(g.normal(0.0, 0.45)))
        params["vignetting"] = float(g.uniform(0.3, 0.9))
        params["sensor_noise"] = float(g.uniform(0.004, 0.02))
        return cls(params, mesh)

    @classmethod
    def from_seed(cls, seed: int, view: int = 0, fov_deg: float = DEFAULT_FOV_DEG, source: str | None = None,
                  units: str = "mm", frame: str = "LPS", tumour: str | None = None,
                  waypoints: str | None = None) -> "MeshScene":
        """View ``view`` of the airway mesh ``source`` (a scene spec's ``mesh:FILE?units=..&frame=..``; without
        one, the shipped branching airway in its own units and frame), look and camera drawn from ``(seed, view)``."""
        if source is None:
            return cls.from_mesh(BRANCHING_MESH_PATH, seed, view, frame="RAS", fov_deg=fov_deg)
        return cls.from_mesh(_mesh_file(source), seed, view, units=units, frame=frame, fov_deg=fov_deg,
                             tumour_path=tumour, waypoints=waypoints)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """A plain-JSON description from which ``from_dict`` rebuilds the identical scene."""
        return json.loads(json.dumps(self.params))

    @classmethod
    def from_dict(cls, d: Any) -> "MeshScene":
        """Rebuild a scene; SceneError naming the first missing or out-of-range field, or a changed mesh file."""
        if not isinstance(d, dict):
            raise SceneError("scene description must be a JSON object")
        if d.get("kind") != cls.kind:
            raise SceneError(f"scene description of kind {shown(d.get('kind'))} is not a mesh scene's")
        if d.get("version") != MESH_SCENE_VERSION:
            raise SceneError(f"scene description version {shown(d.get('version'))} is not {MESH_SCENE_VERSION}")
        required = ("mesh", "sha256", "units", "frame", "seed", "view", "noise_seed", "camera_pose", *_SCALARS,
                    *_VECTORS)
        missing = [k for k in required if k not in d]
        if missing:
            raise SceneError(f"scene description lacks {', '.join(missing)}")
        for key in ("seed", "view", "noise_seed"):
            check_int(d[key], f"scene field '{key}'", 0, MAX_SEED, error=SceneError)
        check_number_fields(d, _SCALARS, _VECTORS, SceneError)
        if d["units"] not in UNITS or d["frame"] not in FRAMES:
            raise SceneError(f"scene fields units={shown(d['units'])} frame={shown(d['frame'])} must be one of "
                             f"{'/'.join(UNITS)} and {'/'.join(FRAMES)}")
        for name, digest in (("mesh", "sha256"), ("tumour_mesh", "tumour_sha256")):
            if name == "tumour_mesh" and d.get(name) is None:
                continue
            if not isinstance(d.get(name), str) or not isinstance(d.get(digest), str):
                raise SceneError(f"scene fields '{name}' and '{digest}' must be a path and its sha256")
            actual = file_sha256(_mesh_file(d[name]))
            if actual != d[digest]:
                raise SceneError(f"mesh file {d[name]} has changed since the scene was made (sha256 {actual[:12]}..., "
                                 f"recorded {d[digest][:12]}...)")
        pose = np.asarray(d["camera_pose"], float) if _is_pose(d["camera_pose"]) else None
        if pose is None or not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6) or \
                not np.array_equal(pose[3], [0.0, 0.0, 0.0, 1.0]) or np.linalg.det(pose[:3, :3]) < 0:
            raise SceneError("malformed scene description: camera_pose must be a 4x4 rigid transform of finite "
                             "numbers (metres)")
        tumour = d.get("tumour_mesh")
        mesh = load_airway_mesh(_mesh_file(d["mesh"]), d["units"], d["frame"], tumour)
        lo, hi = mesh.bounds
        if (pose[:3, 3] < lo).any() or (pose[:3, 3] > hi).any():
            raise SceneError(f"camera_pose translation {pose[:3, 3].round(4).tolist()} m lies outside the mesh's "
                             f"bounds")
        clearance = float(mesh.signed_distance_world(pose[None, :3, 3])[0])
        if clearance <= 0.0:
            raise SceneError(f"camera_pose puts the camera in tissue, {-clearance * 1e3:.2f} mm behind the airway "
                             f"wall")
        escaping = escaping_share(mesh, pose, float(d["fov_deg"]))
        if escaping > MAX_ESCAPING_RAYS:
            raise SceneError(f"this view of mesh {Path(mesh.path).name} sees out through a hole in its surface "
                             f"({100 * escaping:.1f} % of its rays meet no face): close the airway's cut ends")
        return cls(dict(d), mesh)

    # ------------------------------------------------------------------ the Scene door
    def render(self, width: int, height: int) -> Frame:
        """The endoscope frame (rgb, depth in metres with NaN where invalid, tissue) at width x height."""
        return render_mesh_view(self, width, height)

    def view_path(self) -> ViewPath:
        """The camera's path down the lumen from this view (view_path.py; metres, world frame): along the
        centreline from its node nearest the camera down the longest branch ahead, until the camera would come
        within 1.5 mm of the wall."""
        graph = lumen_graph(self.airway_mesh)
        pos = graph.positions
        node = int(np.argmin(np.linalg.norm(pos - self.camera_to_world[:3, 3], axis=1)))
        children: list[list[int]] = [[] for _ in pos]
        for i, p in enumerate(graph.parent):
            if p >= 0:
                children[p].append(i)
        ahead = graph.length_ahead()
        behind, back = [], node                 # a little of the centreline behind the camera, for the smoothing
        while graph.parent[back] >= 0 and len(behind) < 8:
            back = int(graph.parent[back])
            behind.append(back)
        chain = behind[::-1] + [node]
        while children[chain[-1]]:
            chain.append(max(children[chain[-1]], key=lambda c: ahead[c]))
        return path_along(pos[chain], self.camera_to_world, self.airway_mesh.signed_distance_world,
                          MESH_PATH_SMOOTHING_M)

    def at_pose(self, camera_to_world_m: np.ndarray) -> "MeshScene":
        """The same mesh and look seen from another camera pose (4x4 camera_optical -> world, metres)."""
        pose = np.asarray(camera_to_world_m, np.float64).reshape(4, 4)
        return MeshScene({**self.params, "camera_pose": pose.tolist()}, self.airway_mesh)

    def signed_distance(self, points: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Exact distance (metres) from points (..., 3) in camera_optical to the mesh: positive in the lumen."""
        pts = points.detach().to("cpu", torch.float64).numpy() if isinstance(points, torch.Tensor) else \
            np.asarray(points, np.float64)
        pose = self.camera_to_world
        world = pts.reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
        d = self.airway_mesh.signed_distance_world(world).reshape(pts.shape[:-1])
        if not isinstance(points, torch.Tensor):
            return d
        return torch.from_numpy(d).to(points.dtype if points.is_floating_point() else torch.float64)


def _is_pose(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 4 and all(
        isinstance(r, list) and len(r) == 4 and all(_is_number(x) for x in r) for r in v)


def escaping_share(mesh: AirwayMesh, pose: np.ndarray, fov_deg: float) -> float:
    """The share of a view's pixel rays (camera pose ``pose``, 4x4 camera_optical -> world) that meet no face of
    the mesh: 0 inside a closed surface, more where the view sees out through a hole."""
    dirs = pixel_rays(PinholeCamera.from_fov(HOLE_CHECK_PX, HOLE_CHECK_PX, fov_deg)) @ pose[:3, :3].T
    t = cast_rays(mesh, pose[:3, 3], dirs)[0]
    return float(np.isinf(t).mean())


def _sample_pose(mesh: AirwayMesh, g: np.random.Generator, waypoints: str | Path | None,
                 fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """A camera (4x4 camera_optical -> world, m) in the lumen near a centreline node or waypoint, offset by up to
    MAX_OFFSET of the lumen radius, tilted by up to MAX_TILT and rolled at random, looking down the airway, and
    not seeing out through a hole of the surface."""
    if waypoints is None:
        graph = lumen_graph(mesh)
        nodes, forward, radii = graph.positions, graph.forward(), graph.radii
        ahead = graph.length_ahead()
        if (ahead >= MIN_LUMEN_AHEAD_M).any():          # not at a branch's blind end, facing its cap
            radii = np.where(ahead >= MIN_LUMEN_AHEAD_M, radii, 0.0)
    else:
        path = waypoints_from_file(waypoints, UNITS[mesh.units], FRAMES[mesh.frame])
        nodes, forward = np.array([p for p, _ in path]), np.array([f for _, f in path])
        radii = np.maximum(mesh.signed_distance_world(nodes), 0.0)
    usable, holes = np.flatnonzero(radii > CAMERA_CLEARANCE_M), 0.0
    for _ in range(200 if len(usable) else 0):
        i = int(usable[g.integers(len(usable))])
        fwd0 = forward[i]
        e1 = np.cross(fwd0, [1.0, 0.0, 0.0] if abs(fwd0[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(fwd0, e1)
        ang, off = g.uniform(0, 2 * np.pi), g.uniform(0.0, MAX_OFFSET) * radii[i]
        pos = nodes[i] + off * (math.cos(ang) * e1 + math.sin(ang) * e2)
        tilt, tilt_dir = g.uniform(0.0, MAX_TILT), g.uniform(0, 2 * np.pi)
        fwd = _rotation(math.cos(tilt_dir) * e1 + math.sin(tilt_dir) * e2, tilt) @ fwd0
        roll = g.uniform(0, 2 * np.pi)
        x = math.cos(roll) * e1 + math.sin(roll) * e2
        x = x - (x @ fwd) * fwd
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, np.cross(fwd, x), fwd, pos
        if float(mesh.signed_distance_world(pos[None])[0]) > CAMERA_CLEARANCE_M:
            escaping = escaping_share(mesh, pose, fov_deg)
            if escaping <= MAX_ESCAPING_RAYS:
                return pose
            holes = max(holes, escaping)
    if holes:
        raise SceneError(f"every camera place tried in mesh {Path(mesh.path).name} sees out through a hole in its "
                         f"surface (up to {100 * holes:.1f} % of a view's rays meet no face): close the airway's cut "
                         "ends, or give waypoints away from them")
    raise SceneError(f"no camera place with {CAMERA_CLEARANCE_M * 1e3:g} mm clearance inside the lumen of mesh "
                     f"{Path(mesh.path).name} (are its normals out of the air, the lumen closed?)")
