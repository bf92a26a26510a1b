"""Sample airway meshes made by code (no licence questions, small enough for tests): the marching-cubes surface
of a procedural airway's distance field, and a branching tree (trachea, carina, main and lobar bronchi, one
tumour) as a smooth union of tapered capsules. Both in millimetres, world frame RAS, normals out of the air,
tumour faces coloured red (what load_airway_mesh labels tumour).

    python -m probemde_core.sim.sample_meshes DIRECTORY     # branching.ply/.stl/.obj and procedural.ply
    python -m probemde_core.sim.sample_meshes DIRECTORY --trees A:B   # tree_A.ply ...: other trees of its kind
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from .airway import AirwayScene
from .mesh_scene import BRANCHING_MESH_PATH

__all__ = ["procedural_airway_mesh", "airway_scene_mesh", "branching_airway_mesh", "branching_tree",
           "branching_sdf_mm", "write_sample_meshes", "write_branching_trees",
           "BRANCHING_MESH_PATH", "BRANCHING_SEGMENTS_MM", "BRANCHING_TUMOUR_MM", "BRANCHING_BIFURCATIONS_MM"]

TUMOUR_RGBA = (200, 40, 40, 255)
WALL_RGBA = (200, 170, 160, 255)

#: the branching tree's airways: start (3), end (3), radius at the start and at the end (mm); the trachea runs
#: down (-z) from its closed top to the carina at the origin, the right lung is +x
BRANCHING_SEGMENTS_MM = np.array([
    [0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 8.0, 7.5],          # trachea (16 mm wide, 100 mm long)
    [0.0, 0.0, 0.0, 14.0, 0.0, -22.0, 6.0, 5.5],          # right main bronchus: short, steep
    [0.0, 0.0, 0.0, -30.0, 0.0, -22.0, 5.5, 5.0],         # left main bronchus: long, shallow
    [9.0, 0.0, -14.0, 27.0, 2.0, -9.0, 3.6, 3.0],         # right upper lobe
    [14.0, 0.0, -22.0, 19.0, 3.0, -52.0, 5.0, 4.0],       # bronchus intermedius / right lower lobe
    [16.0, 1.0, -34.0, 23.0, 15.0, -44.0, 3.0, 2.6],      # right middle lobe
    [-30.0, 0.0, -22.0, -42.0, 6.0, -8.0, 4.0, 3.4],      # left upper lobe
    [-30.0, 0.0, -22.0, -38.0, -3.0, -56.0, 4.4, 3.8],    # left lower lobe
])
#: where the tree's branches leave a parent (mm): carina, right upper lobe, right middle lobe, left lobar split
BRANCHING_BIFURCATIONS_MM = np.array([[0.0, 0.0, 0.0], [9.0, 0.0, -14.0], [16.0, 1.0, -34.0], [-30.0, 0.0, -22.0]])
#: the tumour: a sphere (centre (3), radius; mm) on the trachea's right wall, bulging 3.5 mm into the lumen
BRANCHING_TUMOUR_MM = np.array([8.5, 0.0, 60.0, 4.0])
BLEND_MM = 2.0


def _smooth_max(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (a - b) / k, 0.0, 1.0)
    return b + (a - b) * h + k * h * (1.0 - h)


#: the segments (rows of BRANCHING_SEGMENTS_MM) that end in a leaf: only their ends move in a randomised tree,
#: so every branch stays attached to its parent
_LEAVES = (3, 5, 6, 7)


def branching_tree(seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The tree's segments and tumour (mm): the designed ones for ``seed`` None, else a tree of the same topology
    drawn from ``seed`` (scaled per axis by 0.85-1.15, radii by 0.8-1.2, leaf ends moved by up to 6 mm, the tumour
    on a random wall of the trachea or a main bronchus, bulging 40-90 % of its 2.5-5 mm radius into the lumen)."""
    if seed is None:
        return BRANCHING_SEGMENTS_MM.copy(), BRANCHING_TUMOUR_MM.copy()
    g = np.random.default_rng([int(seed), 0x7AEE])
    seg = BRANCHING_SEGMENTS_MM.copy()
    scale = g.uniform(0.85, 1.15, 3)
    seg[:, :3] *= scale
    seg[:, 3:6] *= scale
    seg[:, 6:] *= g.uniform(0.8, 1.2) * g.uniform(0.9, 1.1, (len(seg), 1))
    seg[list(_LEAVES), 3:6] += g.uniform(-6.0, 6.0, (len(_LEAVES), 3))
    host = seg[int(g.integers(0, 3))]                               # trachea, right or left main bronchus
    a, b = host[:3], host[3:6]
    h = g.uniform(0.25, 0.75)
    axis = (b - a) / np.linalg.norm(b - a)
    side = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    angle = g.uniform(0, 2 * np.pi)
    normal = np.cos(angle) * side + np.sin(angle) * np.cross(axis, side)
    radius_t = g.uniform(2.5, 5.0)
    wall = host[6] + (host[7] - host[6]) * h
    centre = a + h * (b - a) + normal * (wall + radius_t * (1.0 - g.uniform(0.4, 0.9)))
    return seg, np.array([*centre, radius_t])


def _lumen_mm(q: np.ndarray, segments: np.ndarray = BRANCHING_SEGMENTS_MM) -> np.ndarray:
    """Signed distance (mm, positive inside) of the union of the tree's tapered capsules."""
    out = np.full(len(q), -np.inf)
    for x0, y0, z0, x1, y1, z1, r0, r1 in segments:
        a, axis = np.array([x0, y0, z0]), np.array([x1 - x0, y1 - y0, z1 - z0])
        h = np.clip((q - a) @ axis / (axis @ axis), 0.0, 1.0)
        inside = r0 + (r1 - r0) * h - np.linalg.norm(q - a - h[:, None] * axis, axis=1)
        out = inside if np.isneginf(out).all() else _smooth_max(out, inside, BLEND_MM)
    return out


def _tumour_mm(q: np.ndarray, tumour: np.ndarray = BRANCHING_TUMOUR_MM) -> np.ndarray:
    """Distance (mm) from the tumour's surface, positive outside it."""
    return np.linalg.norm(q - tumour[:3], axis=1) - tumour[3]


def branching_sdf_mm(q: np.ndarray, segments: np.ndarray = BRANCHING_SEGMENTS_MM,
                     tumour: np.ndarray = BRANCHING_TUMOUR_MM) -> np.ndarray:
    """The branching airway's field at world points (N, 3) [mm]: positive in the lumen, tumour tissue excluded."""
    q = np.asarray(q, np.float64).reshape(-1, 3)
    return -_smooth_max(-_lumen_mm(q, segments), -_tumour_mm(q, tumour), 1.0)


def _mesh_field(sdf: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray, pitch: float,
                tumour: Callable[[np.ndarray], np.ndarray]) -> trimesh.Trimesh:
    """Marching cubes of ``sdf`` (mm, positive in the lumen) over the box lo..hi at ``pitch`` mm; faces whose
    centroid ``tumour`` (N,) bool flags are coloured as tumour; normals out of the air."""
    axes = [np.arange(a, b + pitch, pitch) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = np.concatenate([sdf(part) for part in np.array_split(grid, max(1, len(grid) // 500_000))])
    volume = values.reshape([len(a) for a in axes])
    # outside the box counts as tissue, so the surface closes where the box cuts the lumen
    volume = np.pad(volume, 1, constant_values=-1.0)
    verts, faces, _, _ = marching_cubes(volume, 0.0, spacing=(pitch,) * 3)
    mesh = trimesh.Trimesh(verts + np.asarray(lo) - pitch, faces, process=True)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    probe = mesh.triangles_center + 0.3 * pitch * mesh.face_normals
    if np.mean(sdf(probe) > 0) > 0.5:                    # normals into the lumen: turn them out of the air
        mesh.invert()
    colours = np.tile(np.array(WALL_RGBA, np.uint8), (len(mesh.faces), 1))
    colours[tumour(mesh.triangles_center)] = TUMOUR_RGBA
    mesh.visual.face_colors = colours
    return mesh


def branching_airway_mesh(pitch_mm: float = 0.7, seed: int | None = None) -> trimesh.Trimesh:
    """The branching airway tree (mm, RAS; ``seed``: another tree of the same kind, branching_tree), meshed by
    marching cubes at ``pitch_mm``."""
    seg, tumour = branching_tree(seed)
    ends = np.concatenate([seg[:, :3], seg[:, 3:6]])
    r = seg[:, 6:].max() + 2.0
    return _mesh_field(lambda q: branching_sdf_mm(q, seg, tumour), ends.min(0) - r, ends.max(0) + r, pitch_mm,
                       lambda c: _tumour_mm(c, tumour) < _lumen_mm(c, seg))


def procedural_airway_mesh(seed: int, pitch_mm: float = 0.6, box_mm: tuple | None = None) -> trimesh.Trimesh:
    """The marching-cubes surface (mm, the airway's world frame) of procedural airway ``seed``'s field over its
    bounding box, or over ``box_mm`` = (lower corner, upper corner) to mesh only a part (e.g. a camera's view)."""
    return airway_scene_mesh(AirwayScene.from_seed(seed), pitch_mm, box_mm)


def airway_scene_mesh(scene: AirwayScene, pitch_mm: float = 0.6, box_mm: tuple | None = None) -> trimesh.Trimesh:
    """procedural_airway_mesh of a given airway scene (one rebuilt from its description, say)."""
    p = scene.params
    if box_mm is None:
        reach = p["radius_mm"] * 1.2 + np.abs(np.asarray(p["bend"])[0]).sum() * 2 + 2.0
        lo = np.array([-reach, -reach, -26.0])
        hi = np.array([reach, reach, p["length_mm"] + p["branch_length_mm"] + p["radius_mm"] + 2.0])
    else:
        lo, hi = (np.asarray(b, np.float64) for b in box_mm)

    def tumour(c: np.ndarray) -> np.ndarray:
        wall, tum = scene.components_mm(c)
        return tum < wall

    return _mesh_field(scene.sdf_mm, lo, hi, pitch_mm, tumour)


def write_sample_meshes(directory: str | Path) -> list[Path]:
    """Write branching.ply/.stl/.obj and procedural.ply (seed 0) to ``directory``; the paths written."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    branching = branching_airway_mesh()
    paths = [out / f"branching.{ext}" for ext in ("ply", "stl", "obj")] + [out / "procedural.ply"]
    for path in paths[:3]:
        branching.export(path)
    procedural_airway_mesh(0).export(paths[3])
    return paths


def write_branching_trees(directory: str | Path, seeds: range) -> list[Path]:
    """Write the randomised branching trees ``seeds`` (branching_tree) as DIRECTORY/tree_<seed>.ply; the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in seeds:
        paths.append(out / f"tree_{seed}.ply")
        branching_airway_mesh(seed=seed).export(paths[-1], encoding="binary")
    return paths


def write_shipped_mesh() -> Path:
    """(Re)write the package's branching airway mesh (binary PLY)."""
    BRANCHING_MESH_PATH.parent.mkdir(exist_ok=True)
    branching_airway_mesh().export(BRANCHING_MESH_PATH, encoding="binary")
    return BRANCHING_MESH_PATH


if __name__ == "__main__":
    if len(sys.argv) > 3 and sys.argv[2] == "--trees":
        lo, hi = (int(x) for x in sys.argv[3].split(":"))
        written = write_branching_trees(sys.argv[1], range(lo, hi))
    else:
        written = write_sample_meshes(sys.argv[1]) if len(sys.argv) > 1 else [write_shipped_mesh()]
    for path in written:
        print(path)
