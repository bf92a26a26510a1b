"""The lumen's centreline of a mesh airway: the interior voxelised by the exact signed distance (which also gives
the lumen radius at every voxel), skeletonised (skimage, 3-D), turned into a tree of 26-neighbour steps rooted at
the widest end (the trachea), with short spurs pruned; and the camera path along it. Waypoint files give a path
by hand instead.
"""
from __future__ import annotations

import csv
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree
from skimage.morphology import skeletonize

from ..errors import SceneError
from .mesh import AirwayMesh

__all__ = ["AirwayGraph", "lumen_graph", "camera_path", "waypoints_from_file", "MAX_VOXELS"]

#: the voxel grid's size bound (the pitch grows to keep under it)
MAX_VOXELS = 1_500_000
#: voxels per typical lumen radius
VOXELS_PER_RADIUS = 5.0
#: spurs shorter than this many local radii are skeleton noise, not bronchi
SPUR_RADII = 1.5
#: the camera looks along the centreline's direction over this length [m]
HEADING_LENGTH_M = 0.004


@dataclass(frozen=True)
class AirwayGraph:
    """The centreline as a tree: node positions (N, 3) [m, world], lumen radius there (N,) [m], each node's parent
    (-1 at the root, the trachea's end) and the nodes in depth-first order from the root."""

    positions: np.ndarray
    radii: np.ndarray
    parent: np.ndarray
    order: np.ndarray

    @property
    def degree(self) -> np.ndarray:
        """(N,) edges at each node (a node with 3 or more is a bifurcation)."""
        deg = np.bincount(self.parent[self.parent >= 0], minlength=len(self.parent))
        return deg + (self.parent >= 0)

    def length_ahead(self) -> np.ndarray:
        """(N,) length of centreline [m] from each node down its longest branch to a leaf (how far it sees)."""
        ahead = np.zeros(len(self.parent))
        for i in self.order[::-1]:                       # children before their parents
            j = self.parent[i]
            if j >= 0:
                ahead[j] = max(ahead[j], ahead[i] + float(np.linalg.norm(self.positions[i] - self.positions[j])))
        return ahead

    def forward(self) -> np.ndarray:
        """(N, 3) unit directions down the tree (away from the root) at each node, over HEADING_LENGTH_M."""
        fwd = np.zeros_like(self.positions)
        for i in range(len(self.parent)):
            a, length = i, 0.0
            while self.parent[a] >= 0 and length < HEADING_LENGTH_M:
                length += float(np.linalg.norm(self.positions[a] - self.positions[self.parent[a]]))
                a = self.parent[a]
            fwd[i] = self.positions[i] - self.positions[a]
        children = np.flatnonzero(self.parent == self.order[0])
        if len(children):
            fwd[self.order[0]] = fwd[children[0]]
        return fwd / np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-12)


_GRAPHS: dict[tuple, AirwayGraph] = {}
_LOCK = threading.Lock()


def lumen_graph(mesh: AirwayMesh, max_voxels: int = MAX_VOXELS) -> AirwayGraph:
    """The centreline tree of ``mesh``'s lumen (cached per mesh content, units and frame)."""
    key = (mesh.sha256, mesh.units, mesh.frame, int(max_voxels))
    with _LOCK:
        if key in _GRAPHS:
            return _GRAPHS[key]
    graph = _build_graph(mesh, max_voxels)
    with _LOCK:
        return _GRAPHS.setdefault(key, graph)


def _build_graph(mesh: AirwayMesh, max_voxels: int) -> AirwayGraph:
    lo, hi = mesh.bounds
    tm = mesh.mesh
    radius = 2.0 * abs(float(tm.volume)) / float(tm.area) if tm.is_watertight else \
        float(np.ptp(tm.vertices, 0).min()) / 2
    pitch = max(radius / VOXELS_PER_RADIUS, (float(np.prod(hi - lo)) / max_voxels) ** (1 / 3))
    axes = [np.arange(a + pitch / 2, b, pitch) for a, b in zip(lo, hi)]
    shape = tuple(len(a) for a in axes)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    sd = mesh.signed_distance_world(grid).reshape(shape)
    skeleton = skeletonize(sd > 0)
    idx = np.argwhere(skeleton)
    if len(idx) < 2:
        raise SceneError(f"mesh {Path(mesh.path).name} has no lumen wide enough to follow (voxels of "
                         f"{pitch * 1e3:.2g} mm)")
    ids = np.full(shape, -1, np.int64)
    ids[tuple(idx.T)] = np.arange(len(idx))
    pos = grid.reshape(*shape, 3)[tuple(idx.T)]
    rad = sd[tuple(idx.T)]
    padded = np.pad(ids, 1, constant_values=-1)
    rows, cols = [], []
    for off in [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) > (0, 0, 0)]:
        j = padded[tuple((idx + 1 + np.array(off)).T)]
        ok = j >= 0
        rows.append(np.arange(len(idx))[ok])
        cols.append(j[ok])
    r, c = np.concatenate(rows), np.concatenate(cols)
    w = np.linalg.norm(pos[r] - pos[c], axis=1)
    adj = coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                     shape=(len(idx),) * 2).tocsr()
    _, comp = connected_components(adj, directed=False)
    main = comp == np.bincount(comp).argmax()
    deg = np.diff(adj.indptr)
    ends = np.flatnonzero(main & (deg == 1))
    if not len(ends):
        ends = np.flatnonzero(main)
    tree = cKDTree(pos)
    width = [np.median(rad[tree.query_ball_point(pos[e], 4 * rad[e])]) for e in ends]
    root = int(ends[int(np.argmax(width))])
    _, pred = dijkstra(adj, directed=False, indices=root, return_predecessors=True)
    parent = np.where(pred < 0, -1, pred).astype(np.int64)
    keep = main & ((parent >= 0) | (np.arange(len(parent)) == root))
    parent = _prune(parent, keep, pos, rad)
    return _compact(pos, rad, parent, root)


def _prune(parent: np.ndarray, keep: np.ndarray, pos: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """Drop leaf branches shorter than SPUR_RADII lumen radii (noise of the skeleton at walls and caps)."""
    parent = np.where(keep, parent, -2)           # -2: not in the tree
    for _ in range(3):
        live = parent != -2
        children = np.bincount(parent[parent >= 0], minlength=len(parent))
        leaves = np.flatnonzero(live & (children == 0))
        removed = False
        for leaf in leaves:
            path, a, length = [leaf], leaf, 0.0
            while parent[a] >= 0 and children[parent[a]] == 1:
                length += float(np.linalg.norm(pos[a] - pos[parent[a]]))
                a = parent[a]
                path.append(a)
            junction = parent[a]
            if junction >= 0 and length + float(np.linalg.norm(pos[a] - pos[junction])) < SPUR_RADII * rad[junction]:
                parent[path] = -2
                removed = True
        if not removed:
            break
    return parent


def _compact(pos: np.ndarray, rad: np.ndarray, parent: np.ndarray, root: int) -> AirwayGraph:
    live = np.flatnonzero(parent != -2)
    new = np.full(len(parent), -1, np.int64)
    new[live] = np.arange(len(live))
    par = np.where(parent[live] >= 0, new[np.maximum(parent[live], 0)], -1)
    kids: list[list[int]] = [[] for _ in live]
    for i, p in enumerate(par):
        if p >= 0:
            kids[p].append(i)
    order, stack = [], [int(new[root])]
    while stack:                                   # depth first, one branch to its end before the next
        n = stack.pop()
        order.append(n)
        stack.extend(reversed(kids[n]))
    return AirwayGraph(pos[live], rad[live], par, np.asarray(order, np.int64))


def camera_path(mesh: AirwayMesh) -> list[tuple[np.ndarray, np.ndarray]]:
    """(position [m, world], unit forward) along the centreline, depth first from the trachea's end."""
    g = lumen_graph(mesh)
    fwd = g.forward()
    return [(g.positions[i].copy(), fwd[i].copy()) for i in g.order]


def waypoints_from_file(path: str | Path, scale: float = 1.0,
                        flip: np.ndarray = np.ones(3)) -> list[tuple[np.ndarray, np.ndarray]]:
    """Camera waypoints (position [m, world], unit forward) from a CSV with columns x, y, z, dx, dy, dz or a YAML
    list of {position: [x, y, z], forward: [dx, dy, dz]} (under a ``waypoints`` key or at the top), written in the
    mesh file's units and frame: positions times ``scale`` (to metres), both times the frame's axis ``flip``."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"waypoint file {p} does not exist")
    try:
        if p.suffix.lower() == ".csv":
            with p.open(newline="") as fh:
                rows = [[float(r[k]) for k in ("x", "y", "z", "dx", "dy", "dz")] for r in csv.DictReader(fh)]
        else:
            doc = yaml.safe_load(p.read_text())
            items = doc["waypoints"] if isinstance(doc, dict) else doc
            rows = [[float(v) for v in (*w["position"], *w["forward"])] for w in items]
    except (KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
        raise SceneError(f"waypoint file {p} is malformed (need x, y, z, dx, dy, dz per waypoint): "
                         f"{' '.join(str(exc).split())[:80]}") from None
    a = np.asarray(rows, np.float64).reshape(-1, 6) * np.concatenate([scale * np.asarray(flip), flip])
    if not len(a) or not np.isfinite(a).all() or (np.linalg.norm(a[:, 3:], axis=1) < 1e-9).any() or \
            np.abs(a[:, :3]).max() > 1.0:
        raise SceneError(f"waypoint file {p} needs finite positions within 1 m and non-zero directions")
    fwd = a[:, 3:] / np.linalg.norm(a[:, 3:], axis=1, keepdims=True)
    return [(a[i, :3].copy(), fwd[i]) for i in range(len(a))]
