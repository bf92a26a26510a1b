"""Each arm's reachable workspace as a (rho, z) table in its channel-exit frame, IK seeds from it, the per-pixel
reachability mask planners can use (one arm, or the union of several), and which arm a target is sent to.

Turning both tubes together by phi only rotates the tip about the channel axis (and the rotation limits
cover a full turn), so the workspace is a solid of revolution: a 2-D boolean grid over (rho, z), filled
from a dense closed-form sweep of (outer extension, relative rotation, inner extension).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Sequence, Union

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..camera import PinholeCamera
from ..errors import ProbeMDEError
from . import arcs
from .body import DepthMapTissue, NoBodyCheck, Tissue, body_penetration_m, controller_limit_m, known_tissue, \
    seen_tissue
from .arm_config import ArmConfig, load_arm_configs


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def joint_seconds(a: np.ndarray, b: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """Seconds (..., 4) each actuator needs from ``a`` to ``b`` (..., 4; broadcast) at its speed limit, the two
    rotations the short way round."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = np.abs(b - a)
    d[..., 0], d[..., 2] = np.abs(wrap_angle(b[..., 0] - a[..., 0])), np.abs(wrap_angle(b[..., 2] - a[..., 2]))
    return d / np.array([cfg.speeds.rotation_rad_s, cfg.speeds.translation_m_s] * 2)


class Workspace:
    """Reachable set and seed table of one arm configuration (build once; see ``arm_workspace``)."""

    SEED_SHAPE = (33, 72, 25)   # coarse sweep for IK seeds (outer ext, relative rotation, inner ext)

    def __init__(self, cfg: ArmConfig):
        self.cfg = cfg
        base = arcs.base_transform(cfg)
        self._R_cam_ch, self._t_cam_ch = base[:3, :3], base[:3, 3]
        n_o, n_r, n_i = cfg.reachability.samples
        o = np.linspace(*cfg.outer.extension_limits_m, n_o)
        r = np.linspace(0.0, np.pi, n_r)          # (rho, z) is even in the relative rotation
        i = np.linspace(*cfg.inner.extension_limits_m, n_i)
        pts = self._sweep(o, r, i)
        rho = np.hypot(pts[..., 0], pts[..., 1]).ravel()
        z = pts[..., 2].ravel()
        g = cfg.reachability.grid_m
        pad = 3 * g
        self.rho_max = rho.max() + pad
        self.z_min, self.z_max = z.min() - pad, z.max() + pad
        shape = (int(np.ceil(self.rho_max / g)) + 1, int(np.ceil((self.z_max - self.z_min) / g)) + 1)
        grid = np.zeros(shape, dtype=bool)
        grid[np.rint(rho / g).astype(int), np.rint((z - self.z_min) / g).astype(int)] = True
        # close the gaps the finite sweep leaves between samples (spacing up to ~2 cells)
        # (mirrored about rho = 0 so the axis row is not eroded)
        full = np.concatenate([grid[:0:-1], grid], axis=0)
        full = ndimage.binary_closing(full, structure=np.ones((3, 3), bool), iterations=2, border_value=0)
        self.grid = ndimage.binary_fill_holes(full)[shape[0] - 1:]
        # seed table: (rho, z) -> (outer ext, relative rotation, inner ext, azimuth of the tip)
        so, sr, si = (np.linspace(*lim, n) for lim, n in zip(
            (cfg.outer.extension_limits_m, (-np.pi, np.pi), cfg.inner.extension_limits_m), self.SEED_SHAPE))
        sr = sr[:-1] if np.isclose(sr[-1] - sr[0], 2 * np.pi) else sr
        sp = self._sweep(so, sr, si)
        O, Rr, I = np.meshgrid(so, sr, si, indexing="ij")
        self._seed_params = np.stack([O.ravel(), Rr.ravel(), I.ravel(),
                                      np.arctan2(sp[..., 1], sp[..., 0]).ravel()], axis=1)
        self._seed_rz = np.stack([np.hypot(sp[..., 0], sp[..., 1]).ravel(), sp[..., 2].ravel()], axis=1)
        self._tree = cKDTree(self._seed_rz)

    def _sweep(self, outer_ext: np.ndarray, rel_rot: np.ndarray, inner_ext: np.ndarray) -> np.ndarray:
        """Tip points (n_o, n_r, n_i, 3) in the channel frame (outer rotation 0), factored for speed."""
        cfg = self.cfg
        # outer tube pose alone, then the inner tube + wire tip in the outer tip's frame
        straight, curved = arcs.split_extension(outer_ext, cfg.outer.curved_length_m)
        T_o = arcs.trans_z(straight) @ arcs.arc(cfg.outer.curvature_per_m, curved)
        straight, curved = arcs.split_extension(inner_ext, cfg.inner.curved_length_m)
        T_i = arcs.trans_z(straight) @ arcs.arc(cfg.inner.curvature_per_m, curved)
        p_i = (T_i @ np.array([0.0, 0.0, cfg.probe_wire.length_m, 1.0]))[:, :3]        # (n_i, 3)
        Rz = arcs.rot_z(rel_rot)[:, :3, :3]                                              # (n_r, 3, 3)
        rotated = np.einsum("rab,ib->ria", Rz, p_i)                                      # (n_r, n_i, 3)
        return np.einsum("oab,rib->oria", T_o[:, :3, :3], rotated) + T_o[:, None, None, :3, 3]

    # ------------------------------------------------------------------ queries
    def to_channel(self, points_cam: np.ndarray) -> np.ndarray:
        """Points (..., 3) from camera_optical to the channel-exit frame."""
        return (np.asarray(points_cam, dtype=np.float64) - self._t_cam_ch) @ self._R_cam_ch

    def contains(self, points_cam: np.ndarray) -> np.ndarray:
        """Boolean (...) mask: can the probe tip reach these camera_optical points?"""
        p = self.to_channel(points_cam)
        g = self.cfg.reachability.grid_m
        ir = np.rint(np.hypot(p[..., 0], p[..., 1]) / g).astype(np.int64)
        iz = np.rint((p[..., 2] - self.z_min) / g).astype(np.int64)
        ok = (ir < self.grid.shape[0]) & (iz >= 0) & (iz < self.grid.shape[1])
        out = np.zeros(p.shape[:-1], dtype=bool)
        out[ok] = self.grid[ir[ok], iz[ok]]
        return out

    def seed_candidates(self, points_cam: np.ndarray, k: int) -> np.ndarray:
        """k actuator seeds (N, k, 4) per target from the table's nearest (rho, z) entries."""
        p = self.to_channel(points_cam).reshape(-1, 3)
        rz = np.stack([np.hypot(p[:, 0], p[:, 1]), p[:, 2]], axis=1)
        _, idx = self._tree.query(rz, k=k)
        idx = idx.reshape(len(p), k)
        par = self._seed_params[idx]                                  # (N, k, 4)
        phi = np.arctan2(p[:, 1], p[:, 0])[:, None]
        theta_o = wrap_angle(phi - par[..., 3])
        theta_i = wrap_angle(theta_o + par[..., 1])
        return np.stack([theta_o, par[..., 0], theta_i, par[..., 2]], axis=-1)

    def ray_reachable(self, directions: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Boolean (N, T): reachable points t * direction, without runs shorter than min_run_m.

        Dropping short runs removes grid-boundary aliasing (a lone reachable cell where a ray grazes the
        workspace edge) that would otherwise start a trace that cannot continue.
        """
        ok = self.contains(directions[:, None, :] * t[None, :, None])
        step = float(t[1] - t[0]) if len(t) > 1 else 1.0
        n = max(1, int(round(self.cfg.reachability.min_run_m / step)))
        if n > 1:
            ok = ndimage.binary_opening(ok, structure=np.ones((1, n), bool))
        return ok

    def ray_runs(self, directions: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[first, last] indices (N,) of the first contiguous reachable run of ray points t * direction per
        direction (N, 3); -1 for both where no point of the ray is reachable."""
        ok = self.ray_reachable(np.asarray(directions).reshape(-1, 3), np.asarray(t))
        first = np.argmax(ok, axis=1)
        gap = (np.arange(ok.shape[1])[None] >= first[:, None]) & ~ok
        last = np.where(gap.any(axis=1), np.argmax(gap, axis=1) - 1, ok.shape[1] - 1)
        hit = ok.any(axis=1)
        return np.where(hit, first, -1), np.where(hit, last, -1)

    def ray_run(self, direction: np.ndarray, t: np.ndarray) -> tuple[int, int]:
        """``ray_runs`` of one direction (3,), as ints."""
        first, last = self.ray_runs(np.asarray(direction)[None, :], t)
        return int(first[0]), int(last[0])


def trace_start(first: np.ndarray, last: np.ndarray, t: np.ndarray, start_range_m: np.ndarray) -> np.ndarray:
    """Index of the waypoint where a probe's slow trace starts in a reachable run [first, last] of waypoints ``t``
    (m): the first at ``start_range_m`` or beyond (the standoff; NaN: the run's start), within the run."""
    rng = np.asarray(start_range_m, dtype=np.float64)
    at = np.searchsorted(t, np.where(np.isfinite(rng), rng, -np.inf))
    return np.minimum(np.maximum(first, at), last)


def ray_samples_m(cfg: ArmConfig) -> np.ndarray:
    """Parameters t (m) of the waypoints t * ray a probe traces, from probing.min_depth_m to max_range_m."""
    p = cfg.probing
    return np.arange(p.min_depth_m, p.max_range_m + 0.5 * p.waypoint_spacing_m, p.waypoint_spacing_m)


@lru_cache(maxsize=8)
def arm_workspace(cfg: ArmConfig) -> Workspace:
    """The workspace of ``cfg``, built once per process (about a second)."""
    return Workspace(cfg)


#: one arm's config, or several arms' (the union of what they reach)
ArmConfigs = Union[ArmConfig, Sequence[ArmConfig]]


def as_configs(cfg: ArmConfigs | None) -> tuple[ArmConfig, ...]:
    """A tuple of arm configs from one config, a sequence of them, or None (every arm: config.DEFAULT_ARMS)."""
    if cfg is None:
        return load_arm_configs()
    if isinstance(cfg, ArmConfig):
        return (cfg,)
    cfgs = tuple(cfg)
    if not cfgs or not all(isinstance(c, ArmConfig) for c in cfgs):
        raise ProbeMDEError("expected an ArmConfig or a non-empty sequence of ArmConfigs")
    return cfgs


def _mask_ray_t(cfg: ArmConfig) -> np.ndarray:
    """Ray parameters t (m) the reach checks sample, probing.min_depth_m to beyond max_range_m, ray_step_m apart."""
    r = cfg.reachability
    return np.arange(cfg.probing.min_depth_m, cfg.probing.max_range_m + r.depth_margin_m + r.ray_step_m, r.ray_step_m)


def first_runs_m(cfg: ArmConfig, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end t (m) of the first reachable run of each ray t * direction (N, 3); NaN where none.

    That run is the stretch a probe traces (probe.py follows the first run only)."""
    dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    t = _mask_ray_t(cfg)
    start, end = np.full(len(dirs), np.nan), np.full(len(dirs), np.nan)
    ws = arm_workspace(cfg)
    for chunk in np.array_split(np.arange(len(dirs)), max(1, len(dirs) * len(t) // 2_000_000 + 1)):
        if len(chunk) == 0:
            continue
        ok = ws.ray_reachable(dirs[chunk], t)                                    # (n, T)
        has = ok.any(axis=1)
        first = np.argmax(ok, axis=1)
        # first unreachable index after the run starts
        idx = np.arange(len(t))[None, :]
        after = np.where(~ok & (idx > first[:, None]), idx, len(t)).min(axis=1)
        start[chunk] = np.where(has, t[first], np.nan)
        end[chunk] = np.where(has, t[np.maximum(after - 1, 0)], np.nan)
    return start, end


@lru_cache(maxsize=16)
def pixel_rays(camera: PinholeCamera) -> np.ndarray:
    """Unit rays (H * W, 3) through every pixel of ``camera``, row-major (read-only; cached per camera)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    dirs = camera.rays(np.stack([u.ravel(), v.ravel()], axis=1))
    dirs.flags.writeable = False
    return dirs


@lru_cache(maxsize=16)
def pixel_first_runs_m(camera: PinholeCamera, cfg: ArmConfig) -> tuple[np.ndarray, np.ndarray]:
    """``first_runs_m`` of every pixel's ray (row-major, read-only): they depend on the optics and the arm, not on
    the depth, so the reach mask computes them once per camera and arm (a third of its time at 128x128)."""
    start, end = first_runs_m(cfg, pixel_rays(camera))
    start.flags.writeable = end.flags.writeable = False
    return start, end


def _covers(cfg: ArmConfig, start: np.ndarray, end: np.ndarray, t_surface: np.ndarray) -> np.ndarray:
    """Whether runs [start, end] (m along the ray) reach surfaces at range t_surface with the depth margin."""
    margin = cfg.reachability.depth_margin_m
    with np.errstate(invalid="ignore"):
        return (np.isfinite(t_surface) & (t_surface > 0) & (t_surface <= cfg.probing.max_range_m)
                & (start + margin <= t_surface) & (end >= t_surface + margin))


#: workspace-table seeds (contact poses) tried per pixel by the reachability mask's body check
BODY_SEEDS = 3


def _stop_range_m(cfg: ArmConfig, t_surface_m: np.ndarray) -> np.ndarray:
    """Range along the ray where the body check poses the tip: the surface plus the depth margin (a probe stops a
    little inside, after the indentation and the debounce)."""
    return np.asarray(t_surface_m) + cfg.reachability.depth_margin_m


def body_clear(cfg: ArmConfig, points_m: np.ndarray, tissue: Tissue) -> np.ndarray:
    """Boolean (N,): can the arm touch these camera_optical points (N, 3) in a pose whose nominal tube body keeps
    within the controller's limit in ``tissue``? Poses are the workspace table's nearest seeds (BODY_SEEDS, ~0.1 mm
    from the point), all of which must clear; the probe may take another IK branch, and checks every motion as it
    runs (probe.py), so this is the planner's estimate, not the guarantee."""
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    if not len(p):
        return np.zeros(0, dtype=bool)
    seeds = arm_workspace(cfg).seed_candidates(p, BODY_SEEDS).reshape(-1, 4)
    pen = body_penetration_m(*arcs.body_axis_camera(cfg, seeds), tissue).reshape(len(p), BODY_SEEDS)
    return (pen <= controller_limit_m(cfg)).all(axis=1)


def reachability_mask(camera: PinholeCamera, depth_m: np.ndarray, cfg: ArmConfigs | None = None,
                      body: bool = True) -> np.ndarray:
    """Boolean (H, W): pixels whose ray an arm can trace from its first reachable point to the surface.

    ``cfg``: one arm, or several (the union: a pixel counts if any arm reaches it); None = every arm of the
    system (config.DEFAULT_ARMS). ``depth_m`` (H, W) is the depth along z where the ray meets tissue: ground
    truth, or a prediction when a planner must decide before touching. The ray must be continuously reachable
    from its first reachable point (beyond probing.min_depth_m, at least depth_margin_m short of the surface, so
    the approach ends in free space) to depth_margin_m past the surface, and the surface must lie within
    probing.max_range_m. NaN / non-positive depths are unreachable. With ``body`` (default), the arm must also touch
    the surface with its tube body inside the limit in the depth map's tissue (``body_clear``).
    """
    cfgs = as_configs(cfg)
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth {depth.shape} does not match the camera {camera.height}x{camera.width}")
    dirs = pixel_rays(camera)
    t_s = depth.ravel() / dirs[:, 2]                              # range to the surface along each ray
    tissue = seen_tissue(camera, depth, cfgs, std_m=None) if body else None   # the surface the mask is for
    out = np.zeros(len(dirs), dtype=bool)
    for c in cfgs:
        valid = np.isfinite(t_s) & (t_s > 0) & (t_s <= c.probing.max_range_m) & ~out
        idx = np.nonzero(valid)[0]
        if len(idx):
            start, end = (r[idx] for r in pixel_first_runs_m(camera, c))
            covered = _covers(c, start, end, t_s[idx])
            if tissue is not None:
                hit = idx[covered]
                covered[covered] = body_clear(c, dirs[hit] * _stop_range_m(c, t_s[hit])[:, None], tissue)
            out[idx] = covered
    return out.reshape(camera.height, camera.width)


def predicted_reachability_mask(camera: PinholeCamera, depth_m: np.ndarray, variance_m2: np.ndarray | None = None,
                                cfg: ArmConfigs | None = None, margin_std: float = 0.0) -> np.ndarray:
    """reachability_mask in a predicted depth, and with ``margin_std`` > 0 also in that depth made ``margin_std``
    predicted standard deviations shallower: tissue nearer than predicted makes a pixel unreachable (it is felt on
    the approach), so the planners keep to pixels an arm reaches either way (docs/BENCHMARKS.md measures the trade;
    it does not prevent the tube-body stops, whose surface lies deeper than predicted)."""
    mask = reachability_mask(camera, depth_m, cfg)
    if margin_std > 0.0:
        if variance_m2 is None:
            raise ProbeMDEError("a reach margin in predicted standard deviations needs the predicted variance")
        shallower = np.asarray(depth_m, dtype=np.float64) - float(margin_std) * np.sqrt(
            np.maximum(np.asarray(variance_m2, dtype=np.float64), 0.0))
        mask &= reachability_mask(camera, shallower, cfg)
    return mask


def assign_arms(camera: PinholeCamera, pixels: np.ndarray, cfgs: ArmConfigs | None = None,
                depth_m: np.ndarray | None = None, *, tissue: Tissue | NoBodyCheck) -> np.ndarray:
    """Index into ``cfgs`` (None: every arm) of the arm each pixel (n, 2) is sent to: one that reaches its ray.

    Each arm traces the first reachable run of the ray. Without a depth: of the arms that reach the ray, the
    one whose run starts nearest the lens (ties: the one reaching deepest) -- on validation scenes that arm's
    run covers the surface for >99% of the pixels some arm reaches, so no depth is needed. With ``depth_m``
    (n,) (z of the surface, m; e.g. the predicted depth), of the arms whose run covers it as in
    reachability_mask, the one with the widest margin on both sides; with ``tissue`` too, only arms whose body
    stays clear there (``body_clear``) count as covering (a DepthMapTissue gives the depth when ``depth_m`` is
    None); NO_BODY_CHECK leaves the body out, where the caller says why (no default). A ray no arm reaches goes to
    the first arm, where it fails as unreachable and counts as an attempt.
    """
    tissue = known_tissue(tissue)
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    cfgs = as_configs(cfgs)
    if len(cfgs) == 1 or not len(px):
        return np.zeros(len(px), dtype=np.int64)
    if depth_m is None and isinstance(tissue, DepthMapTissue):
        depth_m = tissue.depth_at(px, camera)
    dirs = camera.rays(px)
    runs = [first_runs_m(c, dirs) for c in cfgs]
    start = np.stack([s for s, _ in runs])                                        # (arms, n), NaN: no run
    end = np.stack([e for _, e in runs])
    reach = np.isfinite(start)
    # shallowest start first, then deepest end (lexicographic through a large weight on the start)
    score = np.where(reach, -start * 1e3 + end, -np.inf)
    if depth_m is not None:
        depth = np.asarray(depth_m, dtype=np.float64).reshape(-1)
        if depth.shape != (len(px),):
            raise ValueError(f"{len(px)} pixels but {depth.size} depths")
        t_s = depth / dirs[:, 2]
        covers = np.stack([_covers(c, s, e, t_s) for c, (s, e) in zip(cfgs, runs)])
        if tissue is not None:
            for k, c in enumerate(cfgs):
                covers[k, covers[k]] = body_clear(c, dirs[covers[k]] * _stop_range_m(c, t_s[covers[k]])[:, None],
                                                  tissue)
        margin = np.where(covers, np.minimum(t_s[None] - start, end - t_s[None]), -np.inf)
        score = np.where(covers.any(axis=0)[None], margin, score)
    choice = np.argmax(score, axis=0)
    return np.where(reach.any(axis=0), choice, 0).astype(np.int64)
