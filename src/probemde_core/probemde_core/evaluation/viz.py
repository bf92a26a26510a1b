"""Figures shared by the CLI and reports: colour-mapped depth and scene previews (matplotlib, Agg)."""
from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from ..io_utils import atomic_write


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def colorize_depth(depth_m: np.ndarray, vmin: float | None = None, vmax: float | None = None,
                   cmap: str = "turbo_r") -> np.ndarray:
    """(H, W, 3) uint8 colour image of a depth map (near = warm); NaN pixels black."""
    import matplotlib

    finite = np.isfinite(depth_m)
    lo = np.nanmin(depth_m) if vmin is None and finite.any() else (vmin or 0.0)
    hi = np.nanmax(depth_m) if vmax is None and finite.any() else (vmax or 1.0)
    norm = np.clip((np.nan_to_num(depth_m, nan=lo) - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = (matplotlib.colormaps[cmap](norm)[..., :3] * 255).astype(np.uint8)
    rgb[~finite] = 0
    return rgb


def save_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB or (H, W) uint16 image as PNG, atomically."""
    import cv2

    img = rgb[..., ::-1] if rgb.ndim == 3 else rgb

    def _write(tmp: str) -> None:
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
        if not ok:
            raise OSError(f"PNG encoding failed for {path}")
        with open(tmp, "wb") as fh:
            fh.write(buf.tobytes())

    atomic_write(path, _write)


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> None:
    """Save a matplotlib figure atomically and close it."""
    plt = _plt()
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png"))
    finally:
        plt.close(fig)


def scene_preview(frames: Sequence, titles: Sequence[str], path: str | os.PathLike) -> None:
    """A grid of RGB images above their depth maps (mm, shared colour bar per column)."""
    plt = _plt()
    n = len(frames)
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n + 0.6, 5.4), squeeze=False)
    for i, (frame, title) in enumerate(zip(frames, titles)):
        axes[0, i].imshow(frame.rgb)
        axes[0, i].set_title(title, fontsize=9)
        im = axes[1, i].imshow(frame.depth * 1e3, cmap="turbo_r")
        fig.colorbar(im, ax=axes[1, i], fraction=0.046, pad=0.02, label="depth [mm]")
        for ax in axes[:, i]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("endoscope RGB")
    axes[1, 0].set_ylabel("ground-truth depth")
    fig.tight_layout()
    save_figure(fig, path)


def mesh_path_figure(scenes: Sequence, path: str | os.PathLike, max_points: int = 20000) -> None:
    """The airway mesh of mesh scenes (a point cloud of its vertices), the lumen's centreline graph and each view's
    camera with its viewing direction, in three orthogonal projections (millimetres, the mesh's world frame)."""
    from ..sim.centreline import lumen_graph

    plt = _plt()
    mesh = scenes[0].airway_mesh
    vertices = np.asarray(mesh.mesh.vertices) * 1e3
    pick = np.random.default_rng(0).choice(len(vertices), size=min(max_points, len(vertices)), replace=False)
    graph = lumen_graph(mesh)
    nodes = graph.positions * 1e3
    poses = np.stack([s.camera_to_world for s in scenes])
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.8))
    for ax, (a, b), names in zip(axes, ((0, 1), (0, 2), (1, 2)), (("x", "y"), ("x", "z"), ("y", "z"))):
        ax.scatter(vertices[pick, a], vertices[pick, b], s=0.3, c="0.75", lw=0, rasterized=True)
        child = np.flatnonzero(graph.parent >= 0)
        for i in child:                                   # the centreline, edge by edge
            j = graph.parent[i]
            ax.plot(nodes[[i, j], a], nodes[[i, j], b], c="tab:blue", lw=1.2)
        bifurcations = graph.degree >= 3
        ax.scatter(nodes[bifurcations, a], nodes[bifurcations, b], s=18, c="tab:blue", marker="D", zorder=3)
        pos, fwd = poses[:, :3, 3] * 1e3, poses[:, :3, 2]
        ax.quiver(pos[:, a], pos[:, b], fwd[:, a], fwd[:, b], color="tab:red", scale=18, width=0.006, zorder=4)
        for s, p in zip(scenes, pos):
            ax.annotate(str(s.view), (p[a], p[b]), fontsize=7, color="tab:red", xytext=(3, 3),
                        textcoords="offset points")
        ax.set_aspect("equal")
        ax.set_xlabel(f"{names[0]} [mm]")
        ax.set_ylabel(f"{names[1]} [mm]")
    fig.suptitle(f"{len(scenes)} view(s) of {os.path.basename(str(mesh.path))}: mesh (grey), centreline (blue, "
                 "◆ branches), cameras and their viewing directions (red, numbered by view)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
