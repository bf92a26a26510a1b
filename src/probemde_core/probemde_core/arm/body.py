"""Whole-arm safety: how far the concentric tubes' bodies (not only the probe tip) press into tissue.

The tip is meant to touch; the tubes behind it are not. A tube's surface lies its radius around the backbone,
so a backbone point at signed distance ``sd`` from undeformed tissue puts the surface ``radius - sd`` into it.
The probe wire (the last ``probe_wire.length_m``) is the tip's and is left to the tip's own limit
(safety.max_penetration_m). ``DepthMapTissue`` is the tissue a controller can know: the surface seen in a
depth map (a prediction), as an approximate signed distance; ``seen_tissue`` moves a prediction's surface
safety.body_margin_std of its standard deviations nearer (a surface nearer than predicted is still kept clear of).
"""
from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..camera import PinholeCamera, nearest_pixel, rescale_uv
from ..errors import ProbeMDEError
from .arm_config import ArmConfig

#: points per backbone segment on the tube surfaces' axis (segments are <= 3.8 mm: points <= 0.5 mm apart)
POINTS_PER_SEGMENT = 8


class Tissue(Protocol):
    """Anything with a signed distance (m, negative inside tissue) at camera_optical points (N, 3)."""

    def signed_distance(self, points_m: np.ndarray) -> np.ndarray: ...


def body_axis(backbone_m: np.ndarray, names: list[str], cfg: ArmConfig) -> tuple[np.ndarray, np.ndarray]:
    """Points (B, Q, 3) along the tubes' backbone from the channel exit to the inner tube's end, and each point's
    tube radius (Q,) (m): the body the tip's limit does not cover. ``backbone_m`` (B, P, 3) and ``names`` as
    ArmKinematics.backbone / backbone_names."""
    bb = np.asarray(backbone_m, dtype=np.float64)
    start = next(i for i, n in enumerate(names) if n.endswith("channel_exit"))
    outer_end = next(i for i, n in enumerate(names) if n.endswith("outer_tip"))
    inner_end = next(i for i, n in enumerate(names) if n.endswith("inner_tip"))
    body = bb[:, start:inner_end + 1]
    f = np.arange(POINTS_PER_SEGMENT) / POINTS_PER_SEGMENT
    seg = body[:, :-1, None] + f[None, None, :, None] * (body[:, 1:, None] - body[:, :-1, None])
    points = np.concatenate([seg.reshape(len(bb), -1, 3), body[:, -1:]], axis=1)
    seg_radius = np.where(np.arange(start, inner_end) < outer_end, cfg.outer.outer_diameter_m,
                          cfg.inner.outer_diameter_m) / 2.0
    radius = np.concatenate([np.repeat(seg_radius, POINTS_PER_SEGMENT), [cfg.inner.outer_diameter_m / 2.0]])
    return points, radius


def controller_limit_m(cfg: ArmConfig) -> float:
    """How far the controller lets its nominal tube body press into the tissue it knows (m): the limit less the
    margin for the real arm's deviation from the model."""
    return cfg.safety.max_body_penetration_m - cfg.safety.body_margin_m


def body_penetration_m(points_m: np.ndarray, radius_m: np.ndarray, tissue: Tissue) -> np.ndarray:
    """Deepest press (B,) of the tube surfaces into ``tissue`` per pose (m; <= 0 where the body is clear)."""
    p = np.asarray(points_m, dtype=np.float64)
    sd = np.asarray(tissue.signed_distance(p.reshape(-1, 3)), dtype=np.float64).reshape(p.shape[:2])
    r = np.asarray(radius_m, dtype=np.float64)
    return (np.broadcast_to(r, sd.shape) - sd).max(axis=1)


def carved_penetration_m(points_m: np.ndarray, radius_m: np.ndarray, tissue: Tissue, ray: np.ndarray,
                         free_to_m: np.ndarray, free_radius_m: float) -> np.ndarray:
    """``body_penetration_m`` in ``tissue`` less what the tip has shown to be free: for pose b, the capsule of radius
    ``free_radius_m`` around the stretch of the unit ``ray`` that the tip crossed without touching, from the lens
    to ``free_to_m[b]`` (m). The capsule ends where the tip went furthest, never past it: the tissue the tip
    stopped at lies there."""
    p = np.asarray(points_m, dtype=np.float64)
    sd = np.asarray(tissue.signed_distance(p.reshape(-1, 3)), dtype=np.float64).reshape(p.shape[:2])
    free_to = np.asarray(free_to_m, dtype=np.float64)[:, None]
    along = np.clip(p @ ray, 0.0, np.maximum(free_to - free_radius_m, 0.0))              # (B, Q)
    free = np.where(free_to > 0, free_radius_m - np.linalg.norm(p - along[..., None] * ray, axis=2), -np.inf)
    r = np.broadcast_to(np.asarray(radius_m, dtype=np.float64), sd.shape)
    return (r - np.maximum(sd, free)).max(axis=1)


def decisive_distance_m(cfgs: Sequence[ArmConfig]) -> float:
    """The largest |signed distance| (m) that can decide a check of these arms in a tissue map: a tube surface of
    radius r at distance d presses r - d, so distances beyond max(r - limit, limit) and the tip's limit never
    change a verdict; a quarter millimetre more, for rounding. A DepthMapTissue capped there is faster."""
    out = 0.0
    for c in cfgs:
        limit = controller_limit_m(c)
        radius = max(c.outer.outer_diameter_m, c.inner.outer_diameter_m) / 2.0
        out = max(out, radius - limit + c.safety.unseen_clearance_m, limit, c.safety.max_body_penetration_m,
                  c.safety.max_penetration_m)
    return out + 0.25e-3


def checked_depth_m(depth_m: np.ndarray, std_m: np.ndarray | None, k: float) -> np.ndarray:
    """The surface the tube bodies are checked against: the depth map (H, W) moved ``k`` of its standard deviations
    ``std_m`` (H, W) nearer the lens, so a surface that lies nearer than predicted is still kept clear of;
    the map itself where ``std_m`` is None (an exact map) or ``k`` is 0."""
    depth = np.asarray(depth_m, dtype=np.float64)
    if std_m is None or k == 0.0:
        return depth
    std = np.asarray(std_m, dtype=np.float64)
    if std.shape != depth.shape:
        raise ProbeMDEError(f"depth std {std.shape} does not match the depth map {depth.shape}")
    with np.errstate(invalid="ignore"):
        bad = np.isfinite(depth) & ~(np.isfinite(std) & (std >= 0.0))
    if bad.any():
        raise ProbeMDEError(f"depth std is not finite and non-negative at {int(bad.sum())} pixels of the map")
    return depth - float(k) * std


def std_of_m(variance_m2: np.ndarray) -> np.ndarray:
    """Standard deviation (m) of a predicted variance map (m^2), as ``seen_tissue`` takes it."""
    return np.sqrt(np.maximum(np.asarray(variance_m2, dtype=np.float64), 0.0))


def body_margin_std(cfgs: Sequence[ArmConfig]) -> float:
    """How many predicted standard deviations nearer these arms' controllers check the surface (the largest of
    their safety.body_margin_std: they share one map)."""
    return max(c.safety.body_margin_std for c in cfgs)


def unseen_clearance_m(cfgs: Sequence[ArmConfig]) -> float:
    """How much nearer than the nearest seen surface these arms' controllers assume tissue outside the view (the
    largest of their safety.unseen_clearance_m: they share one map)."""
    return max(c.safety.unseen_clearance_m for c in cfgs)


def unseen_wall(cfgs: Sequence[ArmConfig]) -> bool:
    """Whether these arms' controllers continue the wall at the view's border toward the lens outside the view
    (safety.unseen_tissue 'wall' on any of them: they share one map)."""
    return any(c.safety.unseen_tissue == "wall" for c in cfgs)


def seen_tissue(camera: PinholeCamera, depth_m: np.ndarray, cfgs: Sequence[ArmConfig], *,
                std_m: np.ndarray | None) -> "DepthMapTissue":
    """The tissue a depth map shows to these arms' controllers and reach masks (distances capped where no check
    of theirs needs them). ``std_m`` (H, W, m) is the map's standard deviation (a prediction's: the surface is
    checked safety.body_margin_std of them nearer, ``checked_depth_m``), or None for an exact map (rendered
    ground truth)."""
    return DepthMapTissue(camera, checked_depth_m(depth_m, std_m, body_margin_std(cfgs)),
                          far_m=decisive_distance_m(cfgs), unseen_m=unseen_clearance_m(cfgs),
                          unseen_wall=unseen_wall(cfgs))


class DepthMapTissue:
    """The tissue surface a depth map shows, as an approximate signed distance (m) in camera_optical.

    Distance is to the nearest back-projected pixel (within about half a pixel's footprint of the true surface
    distance); a point is inside (negative) when it projects into the image behind the surface there. A point
    outside the view is ``unseen_m`` nearer the tissue than its distance to the nearest seen point (tissue the
    camera does not see may lie there); with ``unseen_wall``, at most its signed distance to the wall at the
    view's border continued toward the lens along the optical axis (an airway wraps around the endoscope: the wall seen at the
    image's edge goes on beside the lens, where the tubes leave their channels). Behind occluders counts as free:
    the check is only as good as the map.
    Distances beyond ``far_m`` (default FAR_M) are reported as ``far_m``: the search is much faster, and the arms'
    checks need far less (``seen_tissue``).
    """

    FAR_M = 0.005

    def __init__(self, camera: PinholeCamera, depth_m: np.ndarray, far_m: float = FAR_M, unseen_m: float = 0.0,
                 unseen_wall: bool = False):
        if not far_m > 0:
            raise ValueError(f"far_m must be positive, got {far_m}")
        if not 0 <= unseen_m < far_m:
            raise ValueError(f"unseen_m must be in [0, far_m), got {unseen_m}")
        self.far_m, self.unseen_m, self.unseen_wall = float(far_m), float(unseen_m), bool(unseen_wall)
        depth = np.asarray(depth_m, dtype=np.float64)
        if depth.shape != (camera.height, camera.width):
            raise ValueError(f"depth {depth.shape} does not match the camera {camera.height}x{camera.width}")
        self.camera, self.depth = camera, depth
        v, u = np.mgrid[0:camera.height, 0:camera.width]
        d = depth.ravel()
        ok = np.isfinite(d) & (d > 0)
        uv = np.stack([u.ravel(), v.ravel()], axis=1)[ok]
        self._tree = cKDTree(camera.back_project(uv, d[ok])) if ok.any() else None

    def depth_at(self, pixels_uv: np.ndarray, camera: PinholeCamera) -> np.ndarray:
        """The map's depth (m) at pixels (n, 2) of ``camera`` (the same view at any resolution), nearest pixel."""
        c = self.camera
        rows, cols = nearest_pixel(rescale_uv(pixels_uv, (camera.width, camera.height), (c.width, c.height)),
                                   c.width, c.height)
        return self.depth[rows, cols]

    def signed_distance(self, points_m: np.ndarray) -> np.ndarray:
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        if self._tree is None:
            return np.full(len(p), np.inf)
        dist, _ = self._tree.query(p, distance_upper_bound=self.far_m)
        dist = np.minimum(dist, self.far_m)
        front = p[:, 2] > 1e-9
        uv = np.full((len(p), 2), -1.0)
        uv[front], _ = self.camera.project(p[front])
        inside = front & self.camera.contains(uv)
        cols = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, self.camera.width - 1)
        rows = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, self.camera.height - 1)
        with np.errstate(invalid="ignore"):
            behind = inside & (p[:, 2] > self.depth[rows, cols])
        out = np.where(behind, -dist, np.where(inside, dist, dist - self.unseen_m))
        if self.unseen_wall and not inside.all():
            out[~inside] = np.minimum(out[~inside], self._border_wall_distance(p[~inside]))
        return out

    def _border_wall_distance(self, points_m: np.ndarray) -> np.ndarray:
        """Signed distance (N,) of points outside the view to the wall at the nearest border pixel, continued
        toward the lens parallel to the optical axis: negative beyond it (outward of the border), +inf where the
        border pixel shows no surface."""
        c, p = self.camera, points_m
        z = np.maximum(p[:, 2], 1e-6)
        u, v = c.cx + c.fx * p[:, 0] / z, c.cy + c.fy * p[:, 1] / z
        rows, cols = nearest_pixel(np.stack([u, v], axis=1), c.width, c.height)
        d = self.depth[rows, cols]
        ex, ey = (cols - c.cx) / c.fx * d, (rows - c.cy) / c.fy * d
        with np.errstate(invalid="ignore"):
            beyond_x = np.where(u < 0, ex - p[:, 0], np.where(u > c.width - 1, p[:, 0] - ex, -np.inf))
            beyond_y = np.where(v < 0, ey - p[:, 1], np.where(v > c.height - 1, p[:, 1] - ey, -np.inf))
        beyond = np.maximum(beyond_x, beyond_y)
        return np.where(np.isfinite(d) & (d > 0) & np.isfinite(beyond), -beyond, np.inf)


class NoBodyCheck:
    """The type of ``NO_BODY_CHECK``."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "NO_BODY_CHECK"


#: the explicit choice to check no tube body against tissue: the body-check functions (probe, probe_target,
#: probe_batch, assign_arms, ...) take a tissue with no default, and a caller that skips the check passes this and
#: says why in a comment
NO_BODY_CHECK = NoBodyCheck()


def known_tissue(tissue: "Tissue | NoBodyCheck") -> "Tissue | None":
    """The tissue a body check uses: ``tissue`` itself, None for NO_BODY_CHECK; a ProbeMDEError for anything without
    a signed distance (None included), so no check is ever skipped silently."""
    if isinstance(tissue, NoBodyCheck):
        return None
    if not callable(getattr(tissue, "signed_distance", None)):
        raise ProbeMDEError(f"no tissue to check the tube bodies against (got {tissue!r}): give a tissue map "
                            "(e.g. seen_tissue of the predicted depth), or NO_BODY_CHECK where the check is skipped "
                            "on purpose")
    return tissue
