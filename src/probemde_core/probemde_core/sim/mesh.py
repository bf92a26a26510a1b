"""Triangle-mesh airways (CT segmentations as STL, OBJ or PLY): loading, unit and frame conversion, checks, and
the structures every query of one mesh shares (ray intersector, distance hierarchy), built once.

The world frame of a loaded mesh is RAS (x to the patient's right, y anterior, z superior; right-handed), in
metres; an LPS file (DICOM's patient frame) has x and y flipped. A segmentation is the closed surface of the
air, so after orientation its face normals point out of the air, into tissue; the lumen side is minus the normal.
Faces are labelled 1 (airway wall) or 2 (tumour: faces of a second mesh, or reddish faces of a coloured file).
"""
from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ..errors import SceneError
from .mesh_distance import MeshDistance, build_mesh_distance, mesh_signed_distance

__all__ = ["AirwayMesh", "load_airway_mesh", "MAX_TRIANGLES", "MESH_SUFFIXES", "WALL", "TUMOUR"]

MESH_SUFFIXES = (".stl", ".obj", ".ply")
#: more triangles than this is a whole-body surface or an unsimplified marching-cubes output, not one airway
MAX_TRIANGLES = 2_000_000
UNITS = {"mm": 1e-3, "m": 1.0}
FRAMES = {"RAS": np.array([1.0, 1.0, 1.0]), "LPS": np.array([-1.0, -1.0, 1.0])}
WALL, TUMOUR = 1, 2
#: plausible airway sizes [m]: the mesh's largest side, and its typical lumen width (4 volume / area, a tube's
#: diameter); outside these the units are wrong
EXTENT_RANGE_M = (0.005, 1.0)
WIDTH_RANGE_M = (0.001, 0.2)


@dataclass(eq=False)
class AirwayMesh:
    """One loaded airway surface in metres (world frame RAS) with its face labels and shared query structures."""

    mesh: trimesh.Trimesh          # normals point out of the air (into tissue)
    labels: np.ndarray             # (F,) uint8: WALL or TUMOUR
    sha256: str                    # of the file's bytes (of both files' where a tumour mesh is given)
    path: str
    units: str
    frame: str
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _intersector: Any = field(default=None, repr=False)
    _distance: MeshDistance | None = field(default=None, repr=False)
    _normals: np.ndarray | None = field(default=None, repr=False)

    @property
    def intersector(self) -> Any:
        """Embree ray intersector of the mesh (trimesh.ray.ray_pyembree), built on first use."""
        with self._lock:
            if self._intersector is None:
                from trimesh.ray.ray_pyembree import RayMeshIntersector
                self._intersector = RayMeshIntersector(self.mesh)
            return self._intersector

    @property
    def lumen_vertex_normals(self) -> np.ndarray:
        """(V, 3) unit vertex normals pointing into the lumen (for smooth shading)."""
        with self._lock:
            if self._normals is None:
                self._normals = -np.asarray(self.mesh.vertex_normals, np.float64)
            return self._normals

    @property
    def distance(self) -> MeshDistance:
        """The exact signed-distance structure (positive in the lumen), built on first use."""
        with self._lock:
            if self._distance is None:
                self._distance = build_mesh_distance(self.mesh.vertices, self.mesh.faces, -self.mesh.face_normals)
            return self._distance

    def signed_distance_world(self, points_m: np.ndarray) -> np.ndarray:
        """(N,) exact distance [m] from world points (N, 3) [m] to the surface, positive in the lumen."""
        return mesh_signed_distance(self.distance, points_m)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lower and upper corners of the mesh [m]."""
        return np.asarray(self.mesh.bounds, np.float64)


_CACHE: dict[tuple, AirwayMesh] = {}
_CACHE_LOCK = threading.Lock()


_HASHES: dict[tuple, str] = {}


def _sha256(path: Path) -> str:
    """The file's SHA-256, read again only when its size or modification time changed (every scene rebuilt from a
    description checks the hash, and loading checks it again)."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    with _CACHE_LOCK:
        if key in _HASHES:
            return _HASHES[key]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    with _CACHE_LOCK:
        return _HASHES.setdefault(key, digest)


def file_sha256(path: str | Path) -> str:
    """The content hash a mesh scene records of its file (SceneError if it is missing)."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"mesh file {p} does not exist")
    return _sha256(p)


def _read(path: Path, scale: float, flip: np.ndarray, max_triangles: int) -> tuple[trimesh.Trimesh, np.ndarray]:
    """One file as a triangle mesh in metres (RAS) and its per-face tumour flags (reddish faces)."""
    if not path.is_file():
        raise SceneError(f"mesh file {path} does not exist")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SceneError(f"mesh file {path} is not STL, OBJ or PLY (suffix {path.suffix or 'none'})")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:                      # trimesh raises many kinds for a corrupt file
        msg = " ".join(str(exc).split())[:120] or type(exc).__name__
        raise SceneError(f"mesh file {path} is not a readable mesh: {msg}") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(getattr(loaded, "faces", ())) == 0:
        raise SceneError(f"mesh file {path} holds no triangles (empty, or not a mesh)")
    if len(loaded.faces) > max_triangles:
        raise SceneError(f"mesh file {path} has {len(loaded.faces)} triangles, more than the {max_triangles} "
                         f"allowed: decimate it")
    red = np.zeros(len(loaded.faces), bool)
    if loaded.visual.kind in ("face", "vertex"):
        rgb = np.asarray(loaded.visual.face_colors, np.float64)[:, :3]
        red = (rgb[:, 0] > 100) & (rgb[:, 0] >= 1.5 * np.maximum(rgb[:, 1], rgb[:, 2]))
    vertices = np.asarray(loaded.vertices, np.float64) * scale * flip
    if not np.isfinite(vertices).all():
        raise SceneError(f"mesh file {path} has non-finite vertex coordinates")
    faces = np.asarray(loaded.faces, np.int64)
    if np.linalg.det(np.diag(flip)) < 0:          # a mirroring frame change turns the winding over
        faces = faces[:, ::-1]
    return trimesh.Trimesh(vertices, faces, process=False), red


def load_airway_mesh(path: str | Path, units: str = "mm", frame: str = "LPS", tumour_path: str | Path | None = None,
                     max_triangles: int = MAX_TRIANGLES) -> AirwayMesh:
    """Load an airway surface (STL/OBJ/PLY) in ``units`` ("mm" or "m") and ``frame`` ("RAS" or "LPS") as metres
    in RAS, vertices merged, degenerate faces dropped, normals oriented out of the air; faces of ``tumour_path``
    (another mesh) or reddish faces are tumour. A file loaded before (same bytes, same options) is not re-parsed."""
    if units not in UNITS:
        raise SceneError(f"mesh units {units!r} are not one of {', '.join(UNITS)}")
    if frame not in FRAMES:
        raise SceneError(f"mesh frame {frame!r} is not one of {', '.join(FRAMES)}")
    p = Path(path).expanduser().resolve()
    tp = Path(tumour_path).expanduser().resolve() if tumour_path is not None else None
    digest = file_sha256(p) if tp is None else hashlib.sha256(
        (file_sha256(p) + file_sha256(tp)).encode()).hexdigest()
    key = (str(p), str(tp), digest, units, frame, int(max_triangles))
    with _CACHE_LOCK:
        if key in _CACHE:
            return _CACHE[key]
    scale, flip = UNITS[units], FRAMES[frame]
    mesh, red = _read(p, scale, flip, max_triangles)
    labels = np.where(red, TUMOUR, WALL).astype(np.uint8)
    if tp is not None:
        tumour, _ = _read(tp, scale, flip, max_triangles - len(mesh.faces))
        mesh = trimesh.util.concatenate([mesh, tumour])
        labels = np.concatenate([labels, np.full(len(tumour.faces), TUMOUR, np.uint8)])
    keep = mesh.area_faces > (1e-12 * max(float(mesh.area_faces.max()), 1e-300))
    if not keep.any() or float(mesh.area) <= 0.0:
        raise SceneError(f"mesh file {p} is degenerate: its triangles have no area")
    mesh.update_faces(keep)
    labels = labels[keep]
    mesh.merge_vertices()
    keep = mesh.nondegenerate_faces() & (mesh.area_faces > 0.0)    # faces that merging collapsed
    mesh.update_faces(keep)
    labels = labels[keep]
    mesh.remove_unreferenced_vertices()
    _orient(mesh)
    _check_size(mesh, p, units)
    loaded = AirwayMesh(mesh, labels, digest, str(p), units, frame)
    with _CACHE_LOCK:
        return _CACHE.setdefault(key, loaded)


def _orient(mesh: trimesh.Trimesh) -> None:
    """Consistent winding, and for a closed surface normals out of the enclosed air (positive volume)."""
    trimesh.repair.fix_winding(mesh)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()


def _check_size(mesh: trimesh.Trimesh, path: Path, units: str) -> None:
    """SceneError for a mesh no airway is: too large or too small for its units (a mm / m mix-up)."""
    extent = float(np.ptp(mesh.vertices, axis=0).max())
    width = 4.0 * abs(float(mesh.volume)) / float(mesh.area) if mesh.is_watertight else \
        float(np.sort(np.ptp(mesh.vertices, axis=0))[1])
    size = f"mesh {path.name} read in {units} is {extent:.3g} m across with a {width:.3g} m wide lumen"
    if extent > EXTENT_RANGE_M[1] or width > WIDTH_RANGE_M[1]:
        raise SceneError(f"{size}, too large for an airway: " + ("pass --mesh-units mm" if units == "m" else
                                                                 "is it an airway, in mm?"))
    if extent < EXTENT_RANGE_M[0] or width < WIDTH_RANGE_M[0]:
        raise SceneError(f"{size}, too small for an airway: " + ("pass --mesh-units m" if units == "mm" else
                                                                 "is it an airway, in m?"))
