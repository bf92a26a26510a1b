"""Whether a depth map may serve as the tissue the arms check their tube bodies against.

A map that fails a check is not used at all: a wrong map is worse than none (an all-NaN map reads as free space
everywhere), so the arm driver refuses to probe instead. ``tissue_map_problem`` names the first check a map fails;
the last is the map-sanity figure the MDE server published for the prediction (probemde_core.model.map_sanity), where
it came: a map that runs away from its own touches is no tissue to trust.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import PinholeCamera
from ..errors import ProbeMDEError
from ..model.map_sanity import MapSanity, MapSanityLimits

#: how far (relative) a map's own camera info may differ from the camera scaled to the map's size
CAMERA_RTOL = 0.01


@dataclass(frozen=True)
class TissueMapLimits:
    """What a usable tissue map is: at least ``min_valid_share`` of its pixels a depth, every depth within
    [``min_depth_m``, ``max_depth_m``], stamped at most ``max_age_s`` from the targets it is used for, and its
    sanity figure, where known, within ``max_touch_residual`` and ``max_u_ratio`` (MapSanityLimits)."""

    min_valid_share: float = 0.9
    min_depth_m: float = 0.001
    max_depth_m: float = 0.5
    max_age_s: float = 30.0
    max_touch_residual: float = MapSanityLimits.max_touch_residual
    max_u_ratio: float = MapSanityLimits.max_u_ratio

    def __post_init__(self) -> None:
        if not 0.0 < self.min_valid_share <= 1.0:
            raise ProbeMDEError(f"the tissue map's min_valid_share must be in (0, 1], got {self.min_valid_share}")
        if not 0.0 < self.min_depth_m < self.max_depth_m < float("inf"):
            raise ProbeMDEError(f"the tissue map's depth range must be 0 < min < max < inf, got "
                                f"[{self.min_depth_m}, {self.max_depth_m}] m")
        if not 0.0 < self.max_age_s < float("inf"):
            raise ProbeMDEError(f"the tissue map's max_age_s must be positive and finite, got {self.max_age_s}")
        MapSanityLimits(self.max_touch_residual, self.max_u_ratio)   # raises on a bad sanity limit

    @property
    def sanity(self) -> MapSanityLimits:
        """The map-sanity limits."""
        return MapSanityLimits(max_touch_residual=self.max_touch_residual, max_u_ratio=self.max_u_ratio)


def map_camera(camera: PinholeCamera, shape: tuple[int, ...], own: PinholeCamera | None = None) -> PinholeCamera:
    """The camera of a map of ``shape`` (H, W): its ``own`` camera info if given, else ``camera`` scaled to it."""
    return own if own is not None else camera.scaled(int(shape[1]), int(shape[0]))


def _camera_problem(camera: PinholeCamera, shape: tuple[int, int], own: PinholeCamera | None) -> str | None:
    """Why a map of ``shape`` (H, W) does not fit ``camera`` (the camera info of the image it predicts), if it does
    not: a size of another aspect ratio, or its own camera info of another size or other optics."""
    h, w = shape
    if own is None:
        if abs(w * camera.height - h * camera.width) > max(camera.width, camera.height):
            return f"its size {w}x{h} is not the camera's {camera.width}x{camera.height} view at any scale"
        return None
    if (own.width, own.height) != (w, h):
        return f"its size {w}x{h} does not match its camera info ({own.width}x{own.height})"
    want = camera.scaled(w, h)
    close = all(abs(a - b) <= CAMERA_RTOL * max(abs(b), 1.0) for a, b in
                ((own.fx, want.fx), (own.fy, want.fy), (own.cx, want.cx), (own.cy, want.cy)))
    if not close:
        return (f"its camera info (fx {own.fx:g}, fy {own.fy:g}, cx {own.cx:g}, cy {own.cy:g}) is not the camera's "
                f"view at {w}x{h} (fx {want.fx:g}, fy {want.fy:g}, cx {want.cx:g}, cy {want.cy:g})")
    return None


def tissue_map_problem(depth_m: np.ndarray, variance_m2: np.ndarray, camera: PinholeCamera, stamp_ns: int,
                       reference_ns: int, limits: TissueMapLimits, own_camera: PinholeCamera | None = None,
                       planned_stamp_ns: int | None = None, sanity: MapSanity | None = None) -> str | None:
    """Why a predicted depth (H, W, m) and its variance (H, W, m^2) may not serve as the tissue map for targets
    stamped ``reference_ns``, or None when it may. ``camera``: the camera info of the image predicted;
    ``own_camera``: the map's own camera info, if it came with one; ``stamp_ns``: the map's stamp;
    ``planned_stamp_ns``: the stamp of the prediction the targets were planned from, where it is known;
    ``sanity``: the prediction's map-sanity figure, where the MDE server published one."""
    depth = np.asarray(depth_m, dtype=np.float64)
    variance = np.asarray(variance_m2, dtype=np.float64)
    if depth.ndim != 2 or depth.size == 0:
        return f"the map is not a 2-D image (shape {depth.shape})"
    problem = _camera_problem(camera, depth.shape, own_camera)
    if problem is not None:
        return f"the map does not fit the camera: {problem}"
    if variance.shape != depth.shape:
        return f"its variance {variance.shape[::-1]} does not match the map {depth.shape[::-1]}"
    finite = np.isfinite(depth)
    with np.errstate(invalid="ignore"):
        valid = finite & (depth > 0)
        outside = finite & (depth != 0) & ((depth < limits.min_depth_m) | (depth > limits.max_depth_m))
    if outside.any():
        return (f"{int(outside.sum())} of its depths lie outside [{limits.min_depth_m * 1e3:g} mm, "
                f"{limits.max_depth_m:g} m] ({depth[outside].min():g} to {depth[outside].max():g} m)")
    share = float(valid.mean())
    if share < limits.min_valid_share:
        return (f"only {100 * share:.1f}% of its pixels hold a depth (finite, positive; "
                f"at least {100 * limits.min_valid_share:g}% needed)")
    with np.errstate(invalid="ignore"):
        bad_variance = finite & ~(np.isfinite(variance) & (variance >= 0))
    if bad_variance.any():
        return (f"its variance is not finite and non-negative at {int(bad_variance.sum())} pixels where the depth "
                "is finite")
    age_ns, limit_ns = int(reference_ns) - int(stamp_ns), round(limits.max_age_s * 1e9)
    if age_ns > limit_ns:
        return f"it is stale: stamped {age_ns * 1e-9:.1f} s before the targets (at most {limits.max_age_s:g} s)"
    if age_ns < -limit_ns:
        return f"it is stamped {-age_ns * 1e-9:.1f} s after the targets (at most {limits.max_age_s:g} s)"
    if planned_stamp_ns is not None and int(planned_stamp_ns) != int(stamp_ns):
        return (f"it is not the prediction the targets were planned from (stamp {int(stamp_ns)} ns, planned from "
                f"{int(planned_stamp_ns)} ns)")
    problem = None if sanity is None else sanity.problem(limits.sanity)
    if problem is not None:
        return f"the MDE server's sanity figure fails: {problem}"
    return None


@dataclass
class StampedMap:
    """One prediction's parts as they arrive (depth, variance and camera info travel on separate topics), or why
    one could not be read."""

    stamp_ns: int
    depth_m: np.ndarray | None = None
    variance_m2: np.ndarray | None = None
    camera: PinholeCamera | None = None    # the map's own camera info, if it came
    sanity: MapSanity | None = None        # the MDE server's sanity figure of the prediction, if it came
    error: str | None = None

    @property
    def complete(self) -> bool:
        """Whether it can be judged: depth and variance are in, or a part was unreadable."""
        return self.error is not None or (self.depth_m is not None and self.variance_m2 is not None)

    def problem(self, camera: PinholeCamera, reference_ns: int, limits: TissueMapLimits,
                planned_stamp_ns: int | None = None) -> str | None:
        """``tissue_map_problem`` of this (complete) map for targets stamped ``reference_ns``."""
        if self.error is not None:
            return self.error
        return tissue_map_problem(self.depth_m, self.variance_m2, camera, self.stamp_ns, reference_ns, limits,
                                  self.camera, planned_stamp_ns, self.sanity)


class TissueMaps:
    """The last ``keep`` predictions to arrive, by stamp, and the prediction each planner status says it planned
    from: which map a batch of targets is to be checked against (``select``). The MDE server sends every camera frame
    its prediction, mostly the same one again: an image equal to the last of its kind is kept once."""

    def __init__(self, keep: int = 256, plans: int = 8):
        self.keep, self.keep_plans = int(keep), int(plans)
        self.maps: dict[int, StampedMap] = {}
        self.plans: list[tuple[int, int]] = []      # (status stamp, prediction stamp), oldest first
        self._last: dict[str, np.ndarray] = {}      # the last image of each part
        self.sanity_published = False               # whether an MDE server has given a map's sanity figure

    def sanity_may_come(self, tissue_map: StampedMap) -> bool:
        """Whether the sanity figure of a complete map may still be on its way: an MDE server publishes figures,
        and this map's has not come (its status and its images travel on separate topics)."""
        return self.sanity_published and tissue_map.error is None and tissue_map.sanity is None

    def add(self, stamp_ns: int, **parts) -> None:
        """A part (depth_m, variance_m2, camera, sanity or error) of the prediction stamped ``stamp_ns``."""
        m = self.maps.setdefault(int(stamp_ns), StampedMap(int(stamp_ns)))
        self.sanity_published |= parts.get("sanity") is not None
        for key, value in parts.items():
            if isinstance(value, np.ndarray):
                last = self._last.get(key)
                if last is not None and last.shape == value.shape and np.array_equal(last, value, equal_nan=True):
                    value = last
                self._last[key] = value
            setattr(m, key, value)
        for old in list(self.maps)[:-self.keep]:            # the first to arrive go first (not the oldest stamps:
            del self.maps[old]                             # a map stamped in the future would never leave)

    def planned(self, status_stamp_ns: int, prediction_stamp_ns: int) -> None:
        """A planner status stamped ``status_stamp_ns`` names the prediction its next targets are planned from."""
        self.plans = [*self.plans, (int(status_stamp_ns), int(prediction_stamp_ns))][-self.keep_plans:]

    def plan_may_come(self, answered_ns: int) -> bool:
        """Whether a planner's status for the next targets may still be on its way: a planner has said what it
        planned from, but not since the targets stamped ``answered_ns`` were answered (a status and its targets
        travel on separate topics; replacement targets come without one)."""
        return bool(self.plans) and self.plans[-1][0] <= int(answered_ns)

    def plan_of(self, targets_stamp_ns: int) -> int | None:
        """The prediction the targets stamped so were planned from: the last planner status before them names it."""
        before = [p for s, p in self.plans if s <= int(targets_stamp_ns)]
        return before[-1] if before else None

    def select(self, targets_stamp_ns: int) -> tuple[StampedMap | None, int | None]:
        """(the map to check targets against, the stamp they were planned from if known). The map is None while
        it is still to come (none yet, or the planned one not yet complete); a planned prediction older than the
        newest map held that is not held comes back as a map whose error says so."""
        plan = self.plan_of(targets_stamp_ns)
        if plan is None:
            done = [m for m in self.maps.values() if m.complete]
            return (max(done, key=lambda m: m.stamp_ns) if done else None), None
        m = self.maps.get(plan)
        if m is not None and m.complete:
            return m, plan
        if m is not None or not self.maps or plan > max(self.maps):
            return None, plan
        return StampedMap(plan, error=f"the prediction the targets were planned from (stamp {plan} ns) was not "
                                      "received or is no longer held"), plan
