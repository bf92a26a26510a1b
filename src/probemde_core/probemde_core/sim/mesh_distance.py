"""Exact signed distance to a triangle mesh: a bounding-volume hierarchy over its triangles, closest points by
branch and bound, and the sign from angle-weighted pseudonormals (Baerentzen and Aanaes 2005), which is exact
for a closed, consistently oriented surface.

Compiled with numba (``nogil``; large batches run on one thread per core as airway_field does) because the arm's
contact model asks for a few hundred points thousands of times per probe. Units are the mesh's (metres here).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .airway_field import _run

__all__ = ["MeshDistance", "build_mesh_distance", "mesh_signed_distance"]

#: triangles per leaf of the hierarchy
LEAF_SIZE = 4


class MeshDistance(NamedTuple):
    """The hierarchy and normals the compiled query reads; build with :func:`build_mesh_distance`."""

    triangles: np.ndarray     # (F, 3, 3) corners, in hierarchy order
    box_min: np.ndarray       # (M, 3) node bounds
    box_max: np.ndarray       # (M, 3)
    child: np.ndarray         # (M,) int64: first child of an inner node (the second is child + 1), -1 at a leaf
    start: np.ndarray         # (M,) int64: a leaf's first triangle
    count: np.ndarray         # (M,) int64: a leaf's triangles
    face_normal: np.ndarray   # (F, 3) unit normals, pointing to the positive side
    edge_normal: np.ndarray   # (F, 3, 3) pseudonormals of edges v0v1, v1v2, v2v0
    vertex_normal: np.ndarray  # (F, 3, 3) pseudonormals of the corners


@njit(cache=True, error_model="numpy")
def _build(centroid: np.ndarray, lo: np.ndarray, hi: np.ndarray, leaf: int):
    n = centroid.shape[0]
    order = np.arange(n)
    cap = 2 * n + 1
    box_min, box_max = np.empty((cap, 3)), np.empty((cap, 3))
    child, start, count = np.full(cap, -1, np.int64), np.zeros(cap, np.int64), np.zeros(cap, np.int64)
    stack_node, stack_s, stack_e = np.empty(128, np.int64), np.empty(128, np.int64), np.empty(128, np.int64)
    stack_node[0], stack_s[0], stack_e[0] = 0, 0, n
    top, used = 1, 1
    while top > 0:
        top -= 1
        node, s, e = stack_node[top], stack_s[top], stack_e[top]
        for k in range(3):
            box_min[node, k] = lo[order[s:e], k].min()
            box_max[node, k] = hi[order[s:e], k].max()
        if e - s <= leaf:
            start[node], count[node] = s, e - s
            continue
        sub = order[s:e]
        spread = np.empty(3)
        for k in range(3):
            spread[k] = centroid[sub, k].max() - centroid[sub, k].min()
        axis = int(np.argmax(spread))
        order[s:e] = sub[np.argsort(centroid[sub, axis])]
        mid = (s + e) // 2
        child[node] = used
        stack_node[top], stack_s[top], stack_e[top] = used, s, mid
        stack_node[top + 1], stack_s[top + 1], stack_e[top + 1] = used + 1, mid, e
        top += 2
        used += 2
    return order, box_min[:used].copy(), box_max[:used].copy(), child[:used].copy(), start[:used].copy(), \
        count[:used].copy()


def build_mesh_distance(vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray) -> MeshDistance:
    """The distance query's structure for a mesh whose unit ``face_normals`` point to the side counted positive."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.asarray(face_normals, np.float64)
    tri = v[f]
    # edge pseudonormals: the sum of the normals of the faces sharing the edge
    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, group = np.unique(edges, axis=0, return_inverse=True)
    group = group.reshape(-1)
    sums = np.zeros((group.max() + 1, 3))
    np.add.at(sums, group, np.repeat(fn, 3, axis=0))
    edge_n = sums[group].reshape(-1, 3, 3)
    # vertex pseudonormals: the sum of the incident faces' normals weighted by their angle at the vertex
    a = np.stack([_angle(tri[:, k], tri[:, (k + 1) % 3], tri[:, (k + 2) % 3]) for k in range(3)], 1)
    vsum = np.zeros((len(v), 3))
    np.add.at(vsum, f.reshape(-1), (a[:, :, None] * fn[:, None, :]).reshape(-1, 3))
    vertex_n = vsum[f]
    order, bmin, bmax, child, start, count = _build(tri.mean(1), tri.min(1), tri.max(1), LEAF_SIZE)
    c = np.ascontiguousarray
    return MeshDistance(c(tri[order]), bmin, bmax, child, start, count, c(fn[order]), c(edge_n[order]),
                        c(vertex_n[order]))


def _angle(at: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    u, w = b - at, c - at
    cos = (u * w).sum(1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1), 1e-30)
    return np.arccos(np.clip(cos, -1.0, 1.0))


@njit(cache=True, inline="always", error_model="numpy")
def _closest_on_triangle(px, py, pz, t: np.ndarray) -> tuple[float, float, float, int]:
    """Closest point of triangle t (3, 3) to p and its feature: 0 inside, 1..3 corner k - 1, 4..6 edge k - 4
    (edges v0v1, v1v2, v2v0); Ericson, Real-Time Collision Detection, 5.1.5."""
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 1
    bpx, bpy, bpz = px - t[1, 0], py - t[1, 1], pz - t[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return t[1, 0], t[1, 1], t[1, 2], 2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        s = d1 / (d1 - d3)
        return ax + s * abx, ay + s * aby, az + s * abz, 4
    cpx, cpy, cpz = px - t[2, 0], py - t[2, 1], pz - t[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return t[2, 0], t[2, 1], t[2, 2], 3
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        s = d2 / (d2 - d6)
        return ax + s * acx, ay + s * acy, az + s * acz, 6
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        s = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        bx, by, bz = t[1, 0], t[1, 1], t[1, 2]
        return bx + s * (t[2, 0] - bx), by + s * (t[2, 1] - by), bz + s * (t[2, 2] - bz), 5
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w, 0


@njit(cache=True, inline="always", error_model="numpy")
def _box_distance2(px, py, pz, lo: np.ndarray, hi: np.ndarray, i: int) -> float:
    dx = max(lo[i, 0] - px, 0.0, px - hi[i, 0])
    dy = max(lo[i, 1] - py, 0.0, py - hi[i, 1])
    dz = max(lo[i, 2] - pz, 0.0, pz - hi[i, 2])
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, inline="always", error_model="numpy")
def _signed_distance(px, py, pz, tri, bmin, bmax, child, start, count, fn, en, vn) -> float:
    best, best_f, best_k = math.inf, -1, 0
    cx = cy = cz = 0.0
    stack = np.empty(64, np.int64)
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        node = stack[top]
        if _box_distance2(px, py, pz, bmin, bmax, node) >= best:
            continue
        c = child[node]
        if c < 0:
            for f in range(start[node], start[node] + count[node]):
                qx, qy, qz, k = _closest_on_triangle(px, py, pz, tri[f])
                d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
                if d2 < best:
                    best, best_f, best_k, cx, cy, cz = d2, f, k, qx, qy, qz
            continue
        da = _box_distance2(px, py, pz, bmin, bmax, c)
        db = _box_distance2(px, py, pz, bmin, bmax, c + 1)
        if da <= db:                              # the nearer child is popped first
            stack[top], stack[top + 1] = c + 1, c
        else:
            stack[top], stack[top + 1] = c, c + 1
        top += 2
    if best_k == 0:
        nx, ny, nz = fn[best_f, 0], fn[best_f, 1], fn[best_f, 2]
    elif best_k <= 3:
        nx, ny, nz = vn[best_f, best_k - 1, 0], vn[best_f, best_k - 1, 1], vn[best_f, best_k - 1, 2]
    else:
        nx, ny, nz = en[best_f, best_k - 4, 0], en[best_f, best_k - 4, 1], en[best_f, best_k - 4, 2]
    d = math.sqrt(best)
    return d if (px - cx) * nx + (py - cy) * ny + (pz - cz) * nz >= 0.0 else -d


@njit(cache=True, nogil=True, error_model="numpy")
def _signed_distance_strided(q: np.ndarray, first: int, step: int, out: np.ndarray, tri, bmin, bmax, child,
                             start, count, fn, en, vn) -> None:
    for i in range(first, q.shape[0], step):
        out[i] = _signed_distance(q[i, 0], q[i, 1], q[i, 2], tri, bmin, bmax, child, start, count, fn, en, vn)


def mesh_signed_distance(md: MeshDistance, points: np.ndarray) -> np.ndarray:
    """(N,) exact distance from points (N, 3) to the mesh, positive on the side its normals point to."""
    q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(q))
    _run(_signed_distance_strided, len(q), (q,), (out, *md))
    return out
