"""Touching a pixel with the simulated arm, as in the paper's physical experiments: back-project the pixel
to a camera ray, trace the ray with the probe tip until the capacitance sensor feels tissue, read the tip
from the kinematics of the measured joints, and re-project it to (u, v, depth).

The controller only knows its nominal model (URDF + config); the simulated world moves the real arm,
whose tube curvatures and camera calibration differ slightly (``model_error``), and evaluates the
sensor on the scene's signed distance at the real tip. Encoder noise corrupts the joint readings the
sensed point is computed from. Those are the error sources of the real system.
"""
from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from ..camera import PinholeCamera
from ..errors import ProbeMDEError
from .policy import check_transit
from .arm_config import ArmConfig, load_arm_config
from .body import DepthMapTissue, NoBodyCheck, Tissue, body_axis, body_penetration_m, carved_penetration_m, \
    controller_limit_m, known_tissue
from .contact import CapacitanceSensor, contact_signal_pf, detect_contact
from .kinematics import ArmKinematics, arm_kinematics
from .safety import advance_stop_index, path_length_from, penetration_m, within_joint_limits
from .workspace import Workspace, arm_workspace, joint_seconds, ray_samples_m, trace_start, wrap_angle

STATUSES = ("contact", "unreachable", "no_contact", "safety_stop")
#: what a safety stop prevented: the tip pressing past its limit, or a tube body pressing into the known tissue
SAFETY_STOPS = ("tip", "body")
#: with transit 'direct': the fractions of the extensions retracted before the joint-space line to the next start,
#: tried in this order (0: one line from pose to pose); the first clear one is taken
TRANSIT_RETRACTIONS = (0.0, 0.25, 0.5, 0.75)


CHUNK_WAYPOINTS = 16        # waypoints solved per IK batch (8 mm at 0.5 mm spacing)
SUBNODES = 10               # FK nodes per waypoint interval; control samples interpolate between them
APPROACH_NODE_M = 1e-4      # FK node spacing (in extension) on the approach move
APPROACH_NODE_RAD = 0.005   # FK node spacing (in tube rotation) on a direct move between probes
CHECK_NODE_M = 2.5e-4       # pose spacing (extension) of the clearance check of a direct move
CHECK_NODE_RAD = 0.02       # pose spacing (rotation) of that check (<= ~0.25 mm of tip motion at ~12 mm reach)
BACKOFF_STRIDE = 10         # control samples per node when timing the back-off along a trace
SEED_CANDIDATES = 8         # workspace-table seeds for the cold IK start
START_TRIES = 4             # waypoints tried for the cold start before giving up
LOOKAHEAD_WAYPOINTS = 8     # waypoints ahead a cold-start branch is checked over
MAX_REAPPROACHES = 2        # branch switches (retract, turn, re-extend) per probe
BRANCH_SEPARATION_S = 0.5   # solutions closer than this (s of motor motion) are the same branch
BODY_CHECK_STRIDE = 10      # control samples between the controller's body checks (<= 0.25 mm of tip motion)
BODY_MEASURE_STRIDE = 5     # control samples between measurements of the real body's penetration


@dataclass
class ProbeResult:
    """Outcome of one probe. Positions in camera_optical metres; ``gt_*`` fields are simulation truth; ``arm`` is
    the name of the arm that probed (ArmConfig.name)."""

    pixel: tuple[float, float]
    status: str
    reason: str = ""
    safety_stop: str = ""                        # one of SAFETY_STOPS when status is 'safety_stop'
    arm: str = ""
    measured_uv: tuple[float, float] | None = None
    depth_m: float = math.nan
    sensed_point_m: np.ndarray | None = None     # the touched surface: sensed_tip_m less the sensor's depth offset
    sensed_tip_m: np.ndarray | None = None       # the tip, from the kinematics of the measured joints
    true_contact_m: np.ndarray | None = None
    gt_depth_m: float = math.nan
    duration_s: float = 0.0
    max_penetration_m: float = 0.0
    max_body_penetration_m: float = 0.0
    felt_on_approach: bool = False
    compute_s: float = 0.0
    time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    actuators: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    commanded_tip_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    tip_path_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    signal_pf: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tare_pf: float = math.nan
    ray_m: np.ndarray | None = None

    @property
    def error_m(self) -> float:
        """Measured minus ground-truth depth at the re-projected pixel (NaN without contact)."""
        return self.depth_m - self.gt_depth_m if self.status == "contact" else math.nan

    def to_json(self) -> dict[str, Any]:
        """The per-probe record of ``probemde probe --json`` (docs/ARCHITECTURE.md); null where undefined."""
        f = lambda x: None if x is None or not math.isfinite(x) else float(x)  # noqa: E731
        return {"pixel": [float(self.pixel[0]), float(self.pixel[1])], "arm": self.arm, "status": self.status,
                "safety_stop": self.safety_stop or None,
                "depth_m": f(self.depth_m), "gt_depth_m": f(self.gt_depth_m), "error_m": f(self.error_m),
                "duration_s": float(self.duration_s), "max_penetration_m": float(self.max_penetration_m),
                "max_body_penetration_m": float(self.max_body_penetration_m)}


class SimulatedArm:
    """One physical arm: the controller's nominal model plus this unit's drawn model errors and state."""

    def __init__(self, cfg: ArmConfig | None = None, rng: np.random.Generator | None = None):
        self.cfg = cfg if cfg is not None else load_arm_config()
        self.rng = rng if rng is not None else np.random.default_rng()
        self.kin: ArmKinematics = arm_kinematics(self.cfg)
        self.ws: Workspace = arm_workspace(self.cfg)
        me = self.cfg.model_error
        self.curvature_scale = tuple(float(1.0 + self.rng.normal(0.0, me.curvature_rel_std)) for _ in range(2))
        axis = self.rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = math.radians(self.rng.normal(0.0, me.base_rotation_std_deg))
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        self._R_err = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
        self._t_err = self.rng.normal(0.0, me.base_offset_std_m, 3)
        self._base = np.asarray(self.cfg.endoscope.arm_base_xyz_m, dtype=np.float64)
        self.lower, self.upper = self.kin.lower.numpy(), self.kin.upper.numpy()
        self.rotations = np.zeros(2)            # tube rotations now (the arm retracts but does not unwind)
        self.parked: np.ndarray | None = None   # actuators where the arm rests between probes, None: retracted

    def nominal_tip(self, actuators: np.ndarray) -> np.ndarray:
        """Tip (B, 3) the controller believes in (URDF model)."""
        return self.kin.forward(np.asarray(actuators).reshape(-1, 4)).numpy()

    def true_tip(self, actuators: np.ndarray) -> np.ndarray:
        """Tip (B, 3) of the real arm: perturbed curvatures and arm-to-camera calibration."""
        p = self.kin.forward(np.asarray(actuators).reshape(-1, 4), self.curvature_scale).numpy()
        return self._base + (p - self._base) @ self._R_err.T + self._t_err

    def true_backbone(self, actuators: np.ndarray) -> np.ndarray:
        """Backbone points (B, P, 3) of the real arm, channel exit to probe tip (for figures, clearance)."""
        p = self.kin.backbone(np.asarray(actuators).reshape(-1, 4), self.curvature_scale).numpy()
        return self._base + (p - self._base) @ self._R_err.T + self._t_err

    def nominal_body(self, actuators: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tube-body points (B, Q, 3) and radii (Q,) the controller believes in (arm.body.body_axis)."""
        bb = self.kin.backbone(np.asarray(actuators).reshape(-1, 4)).numpy()
        return body_axis(bb, self.kin.backbone_names, self.cfg)

    def true_body(self, actuators: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tube-body points (B, Q, 3) and radii (Q,) of the real arm."""
        return body_axis(self.true_backbone(actuators), self.kin.backbone_names, self.cfg)

    def read_encoders(self, actuators: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Encoder readings of ``actuators``: the true values plus Gaussian noise drawn from ``rng``."""
        e = self.cfg.encoder
        std = np.array([e.rotation_std_rad, e.translation_std_m, e.rotation_std_rad, e.translation_std_m])
        return np.asarray(actuators) + rng.normal(0.0, 1.0, np.shape(actuators)) * std

    def home(self) -> np.ndarray:
        """Actuators of the retracted arm at the current tube rotations."""
        return np.array([self.rotations[0], 0.0, self.rotations[1], 0.0])

    def pose(self) -> np.ndarray:
        """Actuators the arm rests at now: parked after a 'direct' transit probe, else retracted (``home``)."""
        return self.parked.copy() if self.parked is not None else self.home()


def _motion_cost(a: np.ndarray, b: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """Seconds of motor motion between actuator vectors (broadcast), rotations wrapped."""
    return joint_seconds(a, b, cfg).sum(-1)


def _retraction_s(actuators: np.ndarray, cfg: ArmConfig) -> float:
    """Seconds to pull both tubes from ``actuators`` (4,) back into the channel at the translation speed."""
    return float(max(actuators[1], actuators[3]) / cfg.speeds.translation_m_s)


def _unwrap_from(prev: np.ndarray, sol: np.ndarray) -> np.ndarray:
    """Rotations of successive solutions (M, 4) made continuous starting from ``prev``."""
    out = sol.copy()
    last = prev.copy()
    for m in range(len(out)):
        for j in (0, 2):
            out[m, j] = last[j] + wrap_angle(out[m, j] - last[j])
        last = out[m]
    return out


def nearest_turn(home: np.ndarray, sols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Each solution's rotations shifted by whole turns to the equivalent inside the limits nearest home."""
    out = sols.copy()
    for j in (0, 2):
        opts = sols[:, j, None] + 2 * np.pi * np.array([-1.0, 0.0, 1.0])[None]          # (N, 3)
        dist = np.where((opts >= lower[j]) & (opts <= upper[j]), np.abs(opts - home[j]), np.inf)
        best = np.argmin(dist, axis=1)
        out[:, j] = np.where(np.isfinite(dist.min(axis=1)), opts[np.arange(len(sols)), best], np.nan)
    return out


def _steps(nodes: np.ndarray, tip_nom: np.ndarray, tip_speed: float, cfg: ArmConfig) -> np.ndarray:
    """Control periods (N-1,) between successive FK nodes at most ``tip_speed`` and the joint speeds apart."""
    dt = cfg.control_dt_s
    vmax = np.array([cfg.speeds.rotation_rad_s, cfg.speeds.translation_m_s] * 2)
    dq = np.abs(np.diff(nodes, axis=0))
    ds = np.linalg.norm(np.diff(tip_nom, axis=0), axis=1)
    steps = np.maximum(np.ceil(np.maximum(ds / (tip_speed * dt), (dq / (vmax * dt)).max(axis=1)) - 1e-9), 1)
    return steps.astype(np.int64)


def _expand(nodes: np.ndarray, tip_nom: np.ndarray, tip_true: np.ndarray, tip_speed: float,
            cfg: ArmConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Control samples between FK nodes: at most ``tip_speed`` and the joint speeds per control period.

    Returns commanded actuators (T, 4), nominal and real tips (T, 3) for each sample after the first node.
    """
    steps = _steps(nodes, tip_nom, tip_speed, cfg)
    seg = np.repeat(np.arange(len(steps)), steps)
    offs = np.arange(steps.sum()) - np.repeat(np.cumsum(steps) - steps, steps)
    frac = ((offs + 1) / steps[seg])[:, None]
    lerp = lambda x: x[seg] + frac * (x[seg + 1] - x[seg])  # noqa: E731
    return lerp(nodes), lerp(tip_nom), lerp(tip_true)


def _route_nodes(route: np.ndarray, step_m: float, step_rad: float) -> np.ndarray:
    """Poses along joint-space lines through ``route`` (R, 4), at most ``step_m`` of extension and ``step_rad`` of
    rotation apart; both ends kept."""
    parts = [route[:1]]
    for a, b in zip(route[:-1], route[1:]):
        d = np.abs(b - a)
        n = int(np.ceil(max(max(d[1], d[3]) / step_m, max(d[0], d[2]) / step_rad)))
        if n > 0:
            parts.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return np.concatenate(parts)


def ground_truth_depth(scene, camera: PinholeCamera, pixel_uv: Sequence[float], far_m: float = 0.15) -> float:
    """Depth z (m) where the ray through sub-pixel (u, v) meets tissue, by sphere tracing the SDF; NaN if none."""
    d = camera.rays(np.asarray(pixel_uv, dtype=np.float64).reshape(1, 2))[0]
    t, prev = 0.0, 0.0
    for _ in range(400):
        sd = float(scene.signed_distance((t * d)[None])[0])
        if sd < 1e-7:
            break
        prev = t
        t += max(0.8 * sd, 1e-6)
        if t > far_m:
            return math.nan
    lo, hi = prev, t
    for _ in range(40):                      # bisection on the sign change
        mid = 0.5 * (lo + hi)
        if float(scene.signed_distance((mid * d)[None])[0]) > 0:
            lo = mid
        else:
            hi = mid
    return float(0.5 * (lo + hi) * d[2])


def surface_point_m(tip_m: np.ndarray, depth_offset_m: float) -> np.ndarray:
    """The touched surface point (3,) a sensed tip position (3,) in camera_optical stands for: ``depth_offset_m``
    nearer the lens along the tip's own camera ray (same pixel), the sensor's calibrated offset for the tissue's
    indentation before contact registers (config sensor.depth_offset_m)."""
    tip = np.asarray(tip_m, dtype=np.float64)
    return tip * (1.0 - depth_offset_m / tip[2]) if tip[2] > depth_offset_m else tip


class _Trace:
    """Accumulated control samples of one probe and the contact / safety decision over them."""

    def __init__(self, arm: SimulatedArm, scene, sensor: CapacitanceSensor, tare_pf: float, t0: float,
                 tissue: Tissue | None, ray: np.ndarray):
        self.arm, self.scene, self.sensor, self.tare, self.t = arm, scene, sensor, tare_pf, t0
        self.tissue, self.ray = tissue, ray
        self.free_to_m = 0.0                # how far along the ray the tip has gone without contact
        self.map_wrong = False              # whether the tip crossed where the tissue model says tissue is
        self.a, self.p_nom, self.p_true, self.sd, self.sig, self.time = [], [], [], [], [], []
        self.outcome: tuple[str, str, int, str] | None = None   # (status, reason, last sample index, safety stop)
        self.n_samples = 0
        self._approach_spans: list[tuple[int, int]] = []

    def in_approach(self, index: int) -> bool:
        """Whether sample ``index`` belongs to an approach move (not to tracing the ray)."""
        return any(a <= index < b for a, b in self._approach_spans)

    def add(self, a: np.ndarray, p_nom: np.ndarray, p_true: np.ndarray, approach: bool = False) -> None:
        """Append samples, sense, and decide whether the probe ends within them."""
        cfg = self.arm.cfg
        first = self.n_samples
        if approach:
            self._approach_spans.append((self.n_samples, self.n_samples + len(a)))
        self.n_samples += len(a)
        times = self.t + cfg.control_dt_s * np.arange(1, len(a) + 1)
        self.t = float(times[-1]) if len(times) else self.t
        sd = self.scene.signed_distance(p_true)
        self.a.append(a), self.p_nom.append(p_nom), self.p_true.append(p_true), self.sd.append(sd)
        self.sig.append(self.sensor.sample(sd, times)), self.time.append(times)
        sig = np.concatenate(self.sig)
        det = detect_contact(sig, self.tare, cfg.sensor)
        n = len(sig)
        if det.first_crossing >= 0:
            stop = advance_stop_index(np.concatenate(self.p_nom), det.first_crossing, cfg)
            confirm = det.contact + cfg.sensor.debounce_samples - 1 if det.contact >= 0 else None
            if confirm is not None and (stop is None or confirm <= stop):
                self.outcome = ("contact", "", confirm, "")
            elif stop is not None:
                self.outcome = ("safety_stop", "contact not confirmed within "
                                f"{cfg.safety.max_advance_after_crossing_m * 1e3:.2f} mm of the first crossing", stop,
                                "tip")
        if self.outcome is None and self.t > cfg.probing.max_duration_s:
            last = int(np.searchsorted(np.concatenate(self.time), cfg.probing.max_duration_s))
            self.outcome = ("no_contact", f"timed out after {cfg.probing.max_duration_s:.0f} s", min(last, n - 1), "")
        if self.tissue is not None and len(a):
            self._check_body(a, p_nom, first)

    def _check_body(self, a: np.ndarray, tips: np.ndarray, first: int) -> None:
        """Stop at the last checked sample before the nominal tube body would break its limit in the tissue the
        controller knows, unless the probe ends earlier anyway."""
        cfg = self.arm.cfg
        limit = controller_limit_m(cfg)
        idx = np.unique(np.r_[np.arange(0, len(a), BODY_CHECK_STRIDE), len(a) - 1])
        # the map is shown wrong once the tip has crossed deeper into its tissue than the tip may ever go into
        # real tissue without contact stopping it; from then on the crossed stretch of the ray counts as free
        t = tips[idx]
        along = t @ self.ray
        on_ray = np.linalg.norm(t - along[:, None] * self.ray, axis=1) <= 2 * cfg.probing.max_cross_track_m
        inside = np.asarray(self.tissue.signed_distance(t), dtype=np.float64)
        wrong = np.logical_or.accumulate(on_ray & (inside < -cfg.safety.max_penetration_m)) | self.map_wrong
        reached = np.maximum(np.maximum.accumulate(np.where(on_ray, along, 0.0)), self.free_to_m)
        pen = carved_penetration_m(*self.arm.nominal_body(a[idx]), self.tissue, self.ray,
                                   np.where(wrong, reached, 0.0), cfg.safety.free_radius_m)
        self.free_to_m, self.map_wrong = float(reached[-1]), bool(wrong[-1])
        bad = np.nonzero(pen > limit)[0]
        if not len(bad):
            return
        k = int(bad[0])
        stop = first + (int(idx[k - 1]) if k > 0 else -1)
        if self.outcome is None or stop < self.outcome[2]:
            self.outcome = ("safety_stop", f"the tube body would press {pen[k] * 1e3:.2f} mm into tissue (the "
                            f"controller's limit: {limit * 1e3:.2f} mm)", stop, "body")

    def arrays(self, end: int | None) -> list[np.ndarray]:
        """Actuators, nominal and real tips, signed distances, signals, times; up to sample ``end`` if given."""
        cat = lambda xs, w: np.concatenate(xs) if xs else np.zeros((0, w) if w else 0)  # noqa: E731
        out = [cat(self.a, 4), cat(self.p_nom, 3), cat(self.p_true, 3), cat(self.sd, 0), cat(self.sig, 0),
               cat(self.time, 0)]
        if end is not None:
            out = [x[:end + 1] for x in out]
        return out


@contextmanager
def _single_thread():
    """Run torch on one thread: the kinematics batches are small, and intra-op threads only contend."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def probe(scene, camera: PinholeCamera, pixel: Sequence[float], arm: SimulatedArm | None = None,
          rng: np.random.Generator | None = None, *, tissue: Tissue | NoBodyCheck,
          start_range_m: float | None = None, transit: str) -> ProbeResult:
    """Trace the camera ray through ``pixel`` (u, v) with the probe tip until contact; see ProbeResult.

    ``scene`` needs ``signed_distance((N, 3) camera_optical m)``; ``camera`` is the frame's PinholeCamera.
    ``arm`` carries the unit's model errors and tube rotations between probes (a fresh one if None);
    ``rng`` draws sensor and encoder noise (the arm's rng if None). ``tissue`` is the tissue the controller
    knows (e.g. ``DepthMapTissue`` of the predicted depth): the probe stops (safety_stop) before its nominal tube
    body would press deeper than safety.max_body_penetration_m into it; there is no default: NO_BODY_CHECK (body.py)
    skips that check where the caller says why. The real body's
    penetration of the scene is measured either way (ProbeResult.max_body_penetration_m). ``start_range_m``: the
    slow trace starts no nearer than this along the ray (see ``standoff_range_m``); None: at its first reachable
    point. ``transit`` (TRANSITS): how the arm gets here from where the last probe left it and where it rests after
    this one; 'direct' moves from probe to probe only where the nominal tubes keep clear of ``tissue``.
    """
    with _single_thread():
        return _probe(scene, camera, pixel, arm, rng, known_tissue(tissue), start_range_m, check_transit(transit))


def standoff_range_m(camera: PinholeCamera, pixel: Sequence[float], tissue: Tissue | NoBodyCheck,
                     cfg: ArmConfig) -> float | None:
    """Where along the pixel's ray (m) the slow trace may start: probing.standoff_m in front of the surface a
    DepthMapTissue predicts there (the tubes get there at approach speed); None without a depth or a standoff."""
    if not isinstance(known_tissue(tissue), DepthMapTissue) or cfg.probing.standoff_m <= 0:
        return None
    uv = np.asarray(pixel, dtype=np.float64).reshape(1, 2)
    depth = float(tissue.depth_at(uv, camera)[0])
    if not (math.isfinite(depth) and depth > 0):
        return None
    return depth / float(camera.rays(uv)[0, 2]) - cfg.probing.standoff_m


def probe_target(scene, camera: PinholeCamera, pixel: Sequence[float], arm: SimulatedArm, rng: np.random.Generator,
                 tissue: Tissue | NoBodyCheck, approach: str, transit: str) -> ProbeResult:
    """One target as the benchmark and the arm driver probe it: with approach 'standoff' and a depth map, the trace
    starts in front of the predicted surface; if tissue is felt before the ray (the prediction was too deep), the
    target is probed again from the ray's first reachable point, and both durations and the deeper of both tip and
    body presses count. ``tissue`` and ``transit``: see probe."""
    start = standoff_range_m(camera, pixel, tissue, arm.cfg) if approach == "standoff" else None
    res = probe(scene, camera, pixel, arm=arm, rng=rng, tissue=tissue, start_range_m=start, transit=transit)
    if start is not None and res.felt_on_approach:
        first = res
        res = probe(scene, camera, pixel, arm=arm, rng=rng, tissue=tissue, transit=transit)
        res.duration_s += first.duration_s
        res.max_penetration_m = max(res.max_penetration_m, first.max_penetration_m)
        res.max_body_penetration_m = max(res.max_body_penetration_m, first.max_body_penetration_m)
    return res


def _probe(scene, camera: PinholeCamera, pixel: Sequence[float], arm: SimulatedArm | None,
           rng: np.random.Generator | None, tissue: Tissue | None, start_range_m: float | None,
           transit: str) -> ProbeResult:
    """Check the pixel, pick the arm and noise rng, and run one probe (see _ProbeRun)."""
    wall0 = time.perf_counter()
    uv = _checked_pixel(camera, pixel)
    arm = arm if arm is not None else SimulatedArm(rng=rng)
    rng = rng if rng is not None else arm.rng
    return _ProbeRun(scene, camera, uv, arm, rng, wall0, tissue, start_range_m, transit).run()


def _checked_pixel(camera: PinholeCamera, pixel: Sequence[float]) -> np.ndarray:
    """The pixel as a float (u, v) array; a clear ProbeMDEError if it is malformed or outside the image."""
    uv = np.asarray(pixel, dtype=np.float64).reshape(-1)
    if uv.shape != (2,) or not np.all(np.isfinite(uv)):
        raise ProbeMDEError(f"a pixel is (u, v); got {pixel!r}")
    if not camera.contains(uv[None])[0]:
        raise ProbeMDEError(f"pixel ({uv[0]:g}, {uv[1]:g}) is outside the {camera.width}x{camera.height} image "
                            f"(u in [0, {camera.width - 1}], v in [0, {camera.height - 1}])")
    return uv


class _ProbeRun:
    """One probe of one pixel's ray: the state its stages share, and one method per stage.

    Stages, in order: workspace and clearance checks, tare, cold start and approach onto the ray, tracing
    the ray chunk by chunk (re-approaching on another IK branch at dead ends), then recording the path and
    classifying the outcome. ``pending`` holds the solved waypoints not yet driven; ``pending[0]`` is where
    the tip is, at ray waypoint ``chunk_start``; ``reached`` is the furthest waypoint driven to so far.
    ``home`` is where the probe starts (the arm's ``pose``: retracted, or parked by the last 'direct' probe).
    ``tissue``: the tissue the controller knows, None where the caller chose NO_BODY_CHECK (``probe``).
    """

    def __init__(self, scene, camera: PinholeCamera, uv: np.ndarray, arm: SimulatedArm,
                 rng: np.random.Generator, wall0_s: float, tissue: Tissue | None,
                 start_range_m: float | None, transit: str):
        self.scene, self.camera, self.uv, self.arm, self.rng = scene, camera, uv, arm, rng
        self.tissue, self.start_range_m, self.transit = tissue, start_range_m, transit
        self.cfg = arm.cfg
        self.wall0_s = wall0_s
        self.ray = camera.rays(uv[None])[0]
        self.result = ProbeResult(pixel=(float(uv[0]), float(uv[1])), status="unreachable", arm=self.cfg.name,
                                  ray_m=self.ray)
        self.t_grid_m = ray_samples_m(self.cfg)
        self.last = -1                              # last ray waypoint inside the workspace
        self.home = arm.pose()
        self.trace: _Trace | None = None
        self.tare_pf = math.nan
        self.prev = self.home                       # last solved waypoint the next chunk continues from
        self.pending = self.home[None]
        self.chunk_start = self.reached = self.reapproaches = 0
        self.pre_s = 0.0                            # seconds spent before the tare (unparking)

    def run(self) -> ProbeResult:
        """Run the stages in order; a failure before the tip reaches the ray ends the probe with its reason."""
        first, self.last = self.arm.ws.ray_run(self.ray, self.t_grid_m)
        if first < 0:
            return self._fail("no point of the ray lies in the arm's workspace")
        if self.start_range_m is not None:         # start the slow trace near the predicted surface
            first = int(trace_start(first, self.last, self.t_grid_m, self.start_range_m))
        home_sd_m = float(self.scene.signed_distance(self.arm.true_tip(self.home))[0])
        if self.arm.parked is not None and self._reads_contact(home_sd_m):
            home_sd_m = self._unpark()
        if home_sd_m <= 0 and self.arm.parked is None:
            return self._fail("the retracted probe tip is already inside tissue (endoscope against the wall)")
        self._tare(home_sd_m)
        found = self._cold_start(first, self.home, None)
        if found is None:
            return self._fail("inverse kinematics found no solution for the start of the ray")
        self._approach(self.home, *found, between_probes=True)
        self._trace_ray()
        self._record_path()
        self._classify()
        return self._done()

    def _fail(self, reason: str) -> ProbeResult:
        """End the probe early with the default status (unreachable) and ``reason``."""
        self.result.reason = reason
        return self._done()

    def _reads_contact(self, sd_m: float) -> bool:
        """Whether the sensor at a tip signed distance ``sd_m`` reads half the threshold or more above its
        baseline: a parked tip resting on tissue (a tip in the mucosa's give below that reads free, and tares)."""
        c = self.cfg.sensor
        return float(contact_signal_pf(np.array([sd_m]), c)[0]) >= 0.5 * c.threshold_pf

    def _unpark(self) -> float:
        """Retract a parked arm whose sensor reads contact into the channel (its seconds count) and start from
        there; the tip's signed distance there."""
        arm = self.arm
        self.pre_s = _retraction_s(self.home, self.cfg)
        arm.parked = None
        self.home = self.prev = arm.home()
        self.pending = self.home[None]
        return float(self.scene.signed_distance(arm.true_tip(self.home))[0])

    def _done(self) -> ProbeResult:
        """Fill ground truth for a probe without contact (for the report), the time spent before the tare, and the
        compute time."""
        res = self.result
        res.duration_s += self.pre_s
        if res.status != "contact":
            res.gt_depth_m = ground_truth_depth(self.scene, self.camera, self.uv)
        res.compute_s = time.perf_counter() - self.wall0_s
        return res

    def _tare(self, home_sd_m: float) -> None:
        """Draw this probe's sensor, tare it in free space at home, and start the trace after the tare."""
        cfg = self.cfg
        sensor = CapacitanceSensor(cfg.sensor, self.rng)
        n_tare = cfg.sensor.tare_samples
        tare_t = cfg.control_dt_s * np.arange(1, n_tare + 1)
        self.tare_pf = float(sensor.sample(np.full(n_tare, home_sd_m), tare_t).mean())
        self.trace = _Trace(self.arm, self.scene, sensor, self.tare_pf, float(tare_t[-1]), self.tissue, self.ray)

    def _cold_start(self, j0: int, current: np.ndarray, avoid: np.ndarray | None) -> tuple[np.ndarray, int] | None:
        """A fresh IK branch (actuators, waypoint) on the first of a few waypoints from j0 that IK can solve.

        The workspace table's edge is a few cells generous, hence several tries. Of the distinct solutions
        from the table's seeds (not ``avoid``'s branch) keep the one whose warm continuation follows the ray
        furthest over a short lookahead (some branches run into a joint limit within millimetres), then the
        least motor motion from ``current``.
        """
        arm, cfg = self.arm, self.cfg
        for j in range(j0, min(j0 + START_TRIES, self.last + 1)):
            target = self.t_grid_m[j] * self.ray
            cands = arm.ws.seed_candidates(target[None], SEED_CANDIDATES)[0]
            sol = arm.kin.solve(np.repeat(target[None], len(cands), 0), cands)
            ok = nearest_turn(current, sol.actuators[sol.success], arm.lower, arm.upper)
            ok = ok[np.isfinite(ok).all(1)]
            if avoid is not None and len(ok):
                ok = ok[_motion_cost(avoid[None], ok, cfg) > BRANCH_SEPARATION_S]
            if len(ok) == 0:
                continue
            prefix = self._lookahead_prefix(j, ok)
            if avoid is not None and prefix.max() == 0:
                continue
            order = np.lexsort((_motion_cost(current[None], ok, cfg), -prefix))
            return ok[order[0]], j
        return None

    def _lookahead_prefix(self, j: int, starts: np.ndarray) -> np.ndarray:
        """Per start (N, 4): how many waypoints after j its warm IK continuation solves before a failure."""
        ahead = np.arange(j + 1, min(j + 1 + LOOKAHEAD_WAYPOINTS, self.last + 1))
        prefix = np.zeros(len(starts))
        if len(ahead):
            look = self.arm.kin.solve(np.tile(self.t_grid_m[ahead, None] * self.ray[None], (len(starts), 1)),
                                      np.repeat(starts, len(ahead), 0), self.cfg.ik.nullspace_gain)
            prefix = np.cumprod(look.success.reshape(len(starts), len(ahead)), axis=1).sum(1)
        return prefix

    def _approach(self, a_from: np.ndarray, start: np.ndarray, j: int, between_probes: bool = False) -> None:
        """Move from ``a_from`` onto the ray at waypoint j (``start``), which becomes the branch followed: with
        transit 'direct', the move from where the last probe parked the arm takes a clear ``_transit_route`` if
        there is one, else the channel's."""
        route = self._transit_route(a_from, start) if between_probes and self.transit == "direct" else None
        if route is not None:
            self._move_along(route)
        else:
            self._move_to(a_from, start)
        self._start_branch(start, j)

    def _transit_route(self, a_from: np.ndarray, a_to: np.ndarray) -> np.ndarray | None:
        """Waypoints (3, 4) of the first TRANSIT_RETRACTIONS route from a parked ``a_from`` to ``a_to`` (retract
        that fraction, then one joint-space line) that keeps clear of the known tissue; None if none does, without
        a known tissue, or when the arm is retracted anyway."""
        if self.tissue is None or max(a_from[1], a_from[3]) <= 0.0:
            return None
        for fraction in TRANSIT_RETRACTIONS:
            pulled = a_from * np.array([1.0, 1.0 - fraction, 1.0, 1.0 - fraction])
            route = np.stack([a_from, pulled, a_to])
            if self._route_clear(route):
                return route
        return None

    def _route_clear(self, route: np.ndarray) -> bool:
        """Whether joint-space lines through ``route`` keep the nominal tip and tube bodies clear of the known
        tissue: never nearer than probing.transit_clearance_m, or than they are at either end (poses the arm is
        at or goes to anyway), and the bodies within the controller's limit."""
        nodes = _route_nodes(route, CHECK_NODE_M, CHECK_NODE_RAD)
        clearance = self.cfg.probing.transit_clearance_m
        tip_sd = np.asarray(self.tissue.signed_distance(self.arm.nominal_tip(nodes)), dtype=np.float64)
        body = body_penetration_m(*self.arm.nominal_body(nodes), self.tissue)
        tip_ok = tip_sd >= min(clearance, tip_sd[0], tip_sd[-1]) - 1e-12
        body_ok = body <= max(-clearance, body[0], body[-1]) + 1e-12
        return bool(tip_ok.all() and body_ok.all() and body.max() <= controller_limit_m(self.cfg))

    def _move_along(self, route: np.ndarray) -> None:
        """Drive the tubes through ``route`` (joint-space lines, rotations and extensions at once)."""
        self._drive_approach(_route_nodes(route, APPROACH_NODE_M, APPROACH_NODE_RAD))

    def _move_to(self, a_from: np.ndarray, a_to: np.ndarray) -> None:
        """Retract to the channel, turn the tubes (the tip does not move while retracted), extend to a_to."""
        pulled = np.array([a_from[0], 0.0, a_from[2], 0.0])
        turned = np.array([a_to[0], 0.0, a_to[2], 0.0])
        n_in = int(np.ceil(max(a_from[1], a_from[3]) / APPROACH_NODE_M)) + 1
        n_out = int(np.ceil(max(a_to[1], a_to[3]) / APPROACH_NODE_M)) + 1
        f_in, f_out = np.linspace(0.0, 1.0, n_in)[:, None], np.linspace(0.0, 1.0, n_out)[:, None]
        self._drive_approach(np.concatenate([a_from + f_in * (pulled - a_from), turned + f_out * (a_to - turned)]))

    def _drive_approach(self, nodes: np.ndarray) -> None:
        """Drive the tubes through FK nodes (N, 4) at approach speed, the samples marked as the approach."""
        arm = self.arm
        a_s, pn_s, pt_s = _expand(nodes, arm.nominal_tip(nodes), arm.true_tip(nodes),
                                  self.cfg.speeds.approach_speed_m_s, self.cfg)
        self.trace.add(a_s, pn_s, pt_s, approach=True)

    def _start_branch(self, start: np.ndarray, j: int) -> None:
        """Make the tip's pose ``start`` at waypoint j the origin of the waypoints solved next."""
        self.prev, self.chunk_start, self.reached = start, j, j
        self.pending = start[None]

    def _trace_ray(self) -> None:
        """Drive and re-solve waypoints until the trace ends, the ray is done, or no IK branch is left."""
        while self.trace.outcome is None:
            dead_end = self._drive_pending() if len(self.pending) > 1 else False
            if self.trace.outcome is not None or self.reached >= self.last:
                return
            nxt = self._solve_next_chunk(dead_end)
            if len(nxt):
                self.pending = np.concatenate([self.prev[None], nxt])
            elif not self._reapproach():
                return

    def _drive_pending(self) -> bool:
        """Drive the tip through the pending waypoints at trace speed; True if it leaves the ray at once.

        FK nodes between successive waypoints become control samples. Where the nominal tip jumps off the
        ray, the part before it is kept and the rest re-solved warm from its end (a dead end if nothing is
        kept: then the next step re-approaches on another branch).
        """
        pending, arm, cfg = self.pending, self.arm, self.cfg
        f = np.linspace(0.0, 1.0, SUBNODES + 1)[1:]
        nodes = np.concatenate([pending[:1], (pending[:-1, None] + f[None, :, None]
                                              * (pending[1:, None] - pending[:-1, None])).reshape(-1, 4)])
        tip_nom = arm.nominal_tip(nodes)
        off = self._off_ray_nodes(tip_nom)
        dead_end = False
        if len(off):
            keep = (int(off[0]) - 1) // SUBNODES
            nodes, self.pending = nodes[:keep * SUBNODES + 1], pending[:keep + 1]
            tip_nom = tip_nom[:len(nodes)]
            dead_end = keep == 0
        if len(nodes) > 1:
            a_s, pn_s, pt_s = _expand(nodes, tip_nom, arm.true_tip(nodes), cfg.speeds.trace_speed_m_s, cfg)
            self.trace.add(a_s, pn_s, pt_s)
        self.reached = self.chunk_start + len(self.pending) - 1
        return dead_end

    def _off_ray_nodes(self, tip_nom: np.ndarray) -> np.ndarray:
        """Indices of nominal tips (N, 3) farther from the ray than probing.max_cross_track_m."""
        along = tip_nom @ self.ray
        cross = np.linalg.norm(tip_nom - along[:, None] * self.ray[None], axis=1)
        return np.nonzero(cross > self.cfg.probing.max_cross_track_m)[0]

    def _solve_next_chunk(self, dead_end: bool) -> np.ndarray:
        """IK for the next chunk of waypoints after the reached one, warm from it (none at a dead end)."""
        self.prev, self.chunk_start = self.pending[-1], self.reached
        if dead_end:
            return np.zeros((0, 4))
        idx = np.arange(self.reached, min(self.reached + CHUNK_WAYPOINTS, self.last + 1))
        velocity = self.pending[-1] - self.pending[-2] if len(self.pending) > 1 else np.zeros(4)
        return self._solve_chunk(idx[1:], self.prev, velocity)

    def _solve_chunk(self, idx: np.ndarray, prev: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """IK solutions (m, 4) for ray waypoints idx, continuous from prev; stops at the first failure.

        Warm start from the last solved waypoint ``prev`` continued linearly by ``velocity`` per waypoint
        (predictor; damped least squares corrects), so IK stays on prev's branch of the redundant (4
        actuators, 3-D tip) solutions.
        """
        if len(idx) == 0:
            return np.zeros((0, 4))
        arm = self.arm
        targets = self.t_grid_m[idx, None] * self.ray[None]
        seeds = prev[None] + np.arange(1, len(idx) + 1)[:, None] * velocity[None]
        sol = arm.kin.solve(targets, np.clip(seeds, arm.lower, arm.upper), self.cfg.ik.nullspace_gain)
        ok = sol.success
        sols = _unwrap_from(prev, sol.actuators[:int(np.argmin(ok)) if not ok.all() else len(ok)])
        inside = (sols >= arm.lower - 1e-12).all(1) & (sols <= arm.upper + 1e-12).all(1)
        return sols[:int(np.argmin(inside)) if not inside.all() else len(inside)]

    def _reapproach(self) -> bool:
        """At a branch's end (joint limit / workspace edge) retract and re-approach the ray one waypoint on.

        As an operator would, on another IK branch; False when none is found or the re-approaches are spent.
        """
        if self.reapproaches >= MAX_REAPPROACHES:
            return False
        found = self._cold_start(self.reached + 1, self.prev, self.prev)
        if found is None:
            return False
        self.reapproaches += 1
        self._approach(self.prev, *found)
        return True

    def _record_path(self) -> None:
        """Copy the samples up to the stopping one into the result; leave the arm at the stop's rotations."""
        arm, cfg, res = self.arm, self.cfg, self.result
        end = self.trace.outcome[2] if self.trace.outcome is not None else None
        a, p_nom, p_true, sd, sig, times = self.trace.arrays(end)
        if not within_joint_limits(a, arm.lower, arm.upper):
            raise RuntimeError("internal error: a commanded actuator left the joint limits")
        res.actuators, res.commanded_tip_m, res.tip_path_m = a, p_nom, p_true
        res.signal_pf, res.time_s, res.tare_pf = sig, times, self.tare_pf
        res.max_penetration_m = penetration_m(sd)
        if len(a):
            idx = np.unique(np.r_[np.arange(0, len(a), BODY_MEASURE_STRIDE), len(a) - 1])
            res.max_body_penetration_m = max(0.0, float(body_penetration_m(*arm.true_body(a[idx]), self.scene).max()))
        stop_a = a[-1] if len(a) else self.home
        if self.transit == "direct":
            leave_s = self._park(a, p_nom, sig)
        else:
            leave_s = _retraction_s(stop_a, cfg)
            arm.parked, arm.rotations = None, np.array([stop_a[0], stop_a[2]])
        res.duration_s = float((times[-1] if len(times) else 0.0) + leave_s)

    def _park(self, a: np.ndarray, p_nom: np.ndarray, signal_pf: np.ndarray) -> float:
        """Back the tubes off along the recorded path, at approach speed, to its last pose at least
        probing.park_backoff_m of path before the tip first felt anything (before the stop if it never did) whose
        nominal tip is probing.transit_clearance_m clear of the known tissue, or to the start pose if there is
        none; park the arm there; the seconds it takes.

        The way back is the way in, and every pose on it before the first threshold crossing was in free space."""
        arm, cfg = self.arm, self.cfg
        if not len(a):
            arm.parked, arm.rotations = self.home.copy(), self.home[[0, 2]].copy()
            return 0.0
        felt = detect_contact(signal_pf, self.tare_pf, cfg.sensor).first_crossing
        ref = felt if felt >= 0 else len(a) - 1
        back = path_length_from(p_nom[::-1], len(a) - 1 - ref)[::-1]          # path from each sample to ref
        far = np.nonzero((back >= cfg.probing.park_backoff_m) & (np.arange(len(a)) <= ref))[0]
        if len(far) and self.tissue is not None:
            clear = np.asarray(self.tissue.signed_distance(p_nom[far]), dtype=np.float64) \
                >= cfg.probing.transit_clearance_m
            far = far[clear]
        elif self.tissue is None:
            far = far[:0]
        if len(far):
            first = int(far[-1])
            path, tips = a[first:], p_nom[first:]
        else:
            first = 0
            path = np.concatenate([self.home[None], a])
            tips = np.concatenate([arm.nominal_tip(self.home), p_nom])
        park = path[0]
        idx = np.unique(np.r_[np.arange(0, len(path), BACKOFF_STRIDE), len(path) - 1])
        steps = _steps(path[idx][::-1], tips[idx][::-1], cfg.speeds.approach_speed_m_s, cfg)
        arm.parked, arm.rotations = park.copy(), park[[0, 2]].copy()
        return float(steps.sum() * cfg.control_dt_s) if len(idx) > 1 else 0.0

    def _classify(self) -> None:
        """Status and reason from the trace's outcome (or from where the ray ended); measure on contact."""
        res = self.result
        if self.trace.outcome is None:
            self._classify_ray_end()
            return
        res.status, res.reason, _, res.safety_stop = self.trace.outcome
        if res.status == "contact":
            self._measure_contact()

    def _classify_ray_end(self) -> None:
        """No contact on the traced part: the whole range was free (no_contact) or the ray left the workspace."""
        p, res, t_grid_m = self.cfg.probing, self.result, self.t_grid_m
        depth_end_m = t_grid_m[min(self.reached, len(t_grid_m) - 1)] * self.ray[2]
        if t_grid_m[self.reached] >= p.max_range_m - 1e-9:
            res.status = "no_contact"
            res.reason = f"no tissue within {p.max_range_m * 1e3:.0f} mm along the ray"
        else:
            res.status = "unreachable"
            res.reason = f"the ray leaves the arm's workspace at depth {depth_end_m * 1e3:.1f} mm before contact"

    def _measure_contact(self) -> None:
        """The sensed point from noisy encoder readings at the contact sample, re-projected to (u, v, depth).

        The sensor's calibrated depth offset is taken off (``surface_point_m``). A contact felt on the approach is
        a real touch, but not of this pixel's ray: reported unreachable.
        """
        arm, res = self.arm, self.result
        c = detect_contact(res.signal_pf, self.tare_pf, self.cfg.sensor).contact
        res.true_contact_m = res.tip_path_m[c]
        if self.trace.in_approach(c):
            res.status, res.felt_on_approach = "unreachable", True
            res.reason = ("tissue felt on the approach, before the tip reached the ray (the tissue on this ray "
                          + ("is nearer than the predicted surface less the standoff)" if self.start_range_m is not None
                             else "is nearer than the arm can bend to)"))
            return
        measured = arm.read_encoders(res.actuators[c], self.rng)
        res.sensed_tip_m = arm.nominal_tip(measured)[0]
        res.sensed_point_m = surface_point_m(res.sensed_tip_m, self.cfg.sensor.depth_offset_m)
        uv_m, z = self.camera.project(res.sensed_point_m[None])
        res.measured_uv = (float(uv_m[0, 0]), float(uv_m[0, 1]))
        res.depth_m = float(z[0])
        res.gt_depth_m = ground_truth_depth(self.scene, self.camera, uv_m[0]) if np.isfinite(uv_m).all() else math.nan
