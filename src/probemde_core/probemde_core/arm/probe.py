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
from .config import ArmConfig, load_arm_config
from .contact import CapacitanceSensor, detect_contact
from .kinematics import ArmKinematics, arm_kinematics
from .safety import advance_stop_index, penetration_m, within_joint_limits
from .workspace import Workspace, arm_workspace, wrap_angle

STATUSES = ("contact", "unreachable", "no_contact", "safety_stop")
CHUNK_WAYPOINTS = 16        # waypoints solved per IK batch (8 mm at 0.5 mm spacing)
SUBNODES = 10               # FK nodes per waypoint interval; control samples interpolate between them
APPROACH_NODE_M = 1e-4      # FK node spacing (in extension) on the approach move
SEED_CANDIDATES = 8         # workspace-table seeds for the cold IK start
START_TRIES = 4             # waypoints tried for the cold start before giving up
LOOKAHEAD_WAYPOINTS = 8     # waypoints ahead a cold-start branch is checked over
MAX_REAPPROACHES = 2        # branch switches (retract, turn, re-extend) per probe
BRANCH_SEPARATION_S = 0.5   # solutions closer than this (s of motor motion) are the same branch


@dataclass
class ProbeResult:
    """Outcome of one probe. Positions in camera_optical metres; ``gt_*`` fields are simulation truth."""

    pixel: tuple[float, float]
    status: str
    reason: str = ""
    measured_uv: tuple[float, float] | None = None
    depth_m: float = math.nan
    sensed_point_m: np.ndarray | None = None
    true_contact_m: np.ndarray | None = None
    gt_depth_m: float = math.nan
    duration_s: float = 0.0
    max_penetration_m: float = 0.0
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
        """The per-probe record of ``probemde probe --json`` (DESIGN.md); null where undefined."""
        f = lambda x: None if x is None or not math.isfinite(x) else float(x)  # noqa: E731
        return {"pixel": [float(self.pixel[0]), float(self.pixel[1])], "status": self.status,
                "depth_m": f(self.depth_m), "gt_depth_m": f(self.gt_depth_m), "error_m": f(self.error_m),
                "duration_s": float(self.duration_s), "max_penetration_m": float(self.max_penetration_m)}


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

    def read_encoders(self, actuators: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        e = self.cfg.encoder
        std = np.array([e.rotation_std_rad, e.translation_std_m, e.rotation_std_rad, e.translation_std_m])
        return np.asarray(actuators) + rng.normal(0.0, 1.0, np.shape(actuators)) * std

    def home(self) -> np.ndarray:
        return np.array([self.rotations[0], 0.0, self.rotations[1], 0.0])


def _motion_cost(a: np.ndarray, b: np.ndarray, cfg: ArmConfig) -> np.ndarray:
    """Seconds of motor motion between actuator vectors (broadcast), rotations wrapped."""
    d = np.abs(b - a)
    d[..., 0], d[..., 2] = np.abs(wrap_angle(b[..., 0] - a[..., 0])), np.abs(wrap_angle(b[..., 2] - a[..., 2]))
    v = np.array([cfg.speeds.rotation_rad_s, cfg.speeds.translation_m_s] * 2)
    return (d / v).sum(-1)


def _unwrap_from(prev: np.ndarray, sol: np.ndarray) -> np.ndarray:
    """Rotations of successive solutions (M, 4) made continuous starting from ``prev``."""
    out = sol.copy()
    last = prev.copy()
    for m in range(len(out)):
        for j in (0, 2):
            out[m, j] = last[j] + wrap_angle(out[m, j] - last[j])
        last = out[m]
    return out


def _nearest_turn(home: np.ndarray, sols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Each solution's rotations shifted by whole turns to the equivalent inside the limits nearest home."""
    out = sols.copy()
    for j in (0, 2):
        opts = sols[:, j, None] + 2 * np.pi * np.array([-1.0, 0.0, 1.0])[None]          # (N, 3)
        dist = np.where((opts >= lower[j]) & (opts <= upper[j]), np.abs(opts - home[j]), np.inf)
        best = np.argmin(dist, axis=1)
        out[:, j] = np.where(np.isfinite(dist.min(axis=1)), opts[np.arange(len(sols)), best], np.nan)
    return out


def _expand(nodes: np.ndarray, tip_nom: np.ndarray, tip_true: np.ndarray, tip_speed: float,
            cfg: ArmConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Control samples between FK nodes: at most ``tip_speed`` and the joint speeds per control period.

    Returns commanded actuators (T, 4), nominal and real tips (T, 3) for each sample after the first node.
    """
    dt = cfg.control_dt_s
    vmax = np.array([cfg.speeds.rotation_rad_s, cfg.speeds.translation_m_s] * 2)
    dq = np.abs(np.diff(nodes, axis=0))
    ds = np.linalg.norm(np.diff(tip_nom, axis=0), axis=1)
    steps = np.maximum(np.ceil(np.maximum(ds / (tip_speed * dt), (dq / (vmax * dt)).max(axis=1)) - 1e-9), 1)
    steps = steps.astype(np.int64)
    seg = np.repeat(np.arange(len(steps)), steps)
    offs = np.arange(steps.sum()) - np.repeat(np.cumsum(steps) - steps, steps)
    frac = ((offs + 1) / steps[seg])[:, None]
    lerp = lambda x: x[seg] + frac * (x[seg + 1] - x[seg])  # noqa: E731
    return lerp(nodes), lerp(tip_nom), lerp(tip_true)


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


class _Trace:
    """Accumulated control samples of one probe and the contact / safety decision over them."""

    def __init__(self, arm: SimulatedArm, scene, sensor: CapacitanceSensor, tare_pf: float, t0: float):
        self.arm, self.scene, self.sensor, self.tare, self.t = arm, scene, sensor, tare_pf, t0
        self.a, self.p_nom, self.p_true, self.sd, self.sig, self.time = [], [], [], [], [], []
        self.outcome: tuple[str, str, int] | None = None     # (status, reason, last sample index)
        self.n_samples = 0
        self._approach_spans: list[tuple[int, int]] = []

    def in_approach(self, index: int) -> bool:
        return any(a <= index < b for a, b in self._approach_spans)

    def add(self, a: np.ndarray, p_nom: np.ndarray, p_true: np.ndarray, approach: bool = False) -> None:
        """Append samples, sense, and decide whether the probe ends within them."""
        cfg = self.arm.cfg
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
                self.outcome = ("contact", "", confirm)
            elif stop is not None:
                self.outcome = ("safety_stop", "contact not confirmed within "
                                f"{cfg.safety.max_advance_after_crossing_m * 1e3:.2f} mm of the first crossing", stop)
        if self.outcome is None and self.t > cfg.probing.max_duration_s:
            last = int(np.searchsorted(np.concatenate(self.time), cfg.probing.max_duration_s))
            self.outcome = ("no_contact", f"timed out after {cfg.probing.max_duration_s:.0f} s", min(last, n - 1))

    def arrays(self, end: int | None):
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
          rng: np.random.Generator | None = None) -> ProbeResult:
    """Trace the camera ray through ``pixel`` (u, v) with the probe tip until contact; see ProbeResult.

    ``scene`` needs ``signed_distance((N, 3) camera_optical m)``; ``camera`` is the frame's PinholeCamera.
    ``arm`` carries the unit's model errors and tube rotations between probes (a fresh one if None);
    ``rng`` draws sensor and encoder noise (the arm's rng if None).
    """
    with _single_thread():
        return _probe(scene, camera, pixel, arm, rng)


def _probe(scene, camera: PinholeCamera, pixel: Sequence[float], arm: SimulatedArm | None,
           rng: np.random.Generator | None) -> ProbeResult:
    wall0 = time.perf_counter()
    uv = np.asarray(pixel, dtype=np.float64).reshape(-1)
    if uv.shape != (2,) or not np.all(np.isfinite(uv)):
        raise ProbeMDEError(f"a pixel is (u, v); got {pixel!r}")
    if not camera.contains(uv[None])[0]:
        raise ProbeMDEError(f"pixel ({uv[0]:g}, {uv[1]:g}) is outside the {camera.width}x{camera.height} image "
                            f"(u in [0, {camera.width - 1}], v in [0, {camera.height - 1}])")
    arm = arm if arm is not None else SimulatedArm(rng=rng)
    rng = rng if rng is not None else arm.rng
    cfg = arm.cfg
    ray = camera.rays(uv[None])[0]
    result = ProbeResult(pixel=(float(uv[0]), float(uv[1])), status="unreachable", ray_m=ray)

    def finish(res: ProbeResult) -> ProbeResult:
        if res.status != "contact":
            res.gt_depth_m = ground_truth_depth(scene, camera, uv)
        res.compute_s = time.perf_counter() - wall0
        return res

    p = cfg.probing
    t_grid = np.arange(p.min_depth_m, p.max_range_m + 0.5 * p.waypoint_spacing_m, p.waypoint_spacing_m)
    first, last = arm.ws.ray_run(ray, t_grid)
    if first < 0:
        result.reason = "no point of the ray lies in the arm's workspace"
        return finish(result)
    home = arm.home()
    home_tip = arm.true_tip(home)
    home_sd = float(scene.signed_distance(home_tip)[0])
    if home_sd <= 0:
        result.reason = "the retracted probe tip is already inside tissue (endoscope against the wall)"
        return finish(result)

    # tare in free space at home
    sensor = CapacitanceSensor(cfg.sensor, rng)
    n_tare = cfg.sensor.tare_samples
    tare_t = cfg.control_dt_s * np.arange(1, n_tare + 1)
    tare = float(sensor.sample(np.full(n_tare, home_sd), tare_t).mean())
    trace = _Trace(arm, scene, sensor, tare, float(tare_t[-1]))

    def solve_chunk(idx: np.ndarray, prev: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """IK solutions (m, 4) for ray waypoints idx, continuous from prev; stops at the first failure.

        Warm start from the last solved waypoint ``prev`` (continued by ``velocity`` per waypoint), so
        damped least squares stays on prev's branch of the redundant (4 actuators, 3-D tip) solutions.
        """
        if len(idx) == 0:
            return np.zeros((0, 4))
        targets = t_grid[idx, None] * ray[None]
        # predictor: continue the last waypoint step linearly (corrector: DLS from there)
        seeds = prev[None] + np.arange(1, len(idx) + 1)[:, None] * velocity[None]
        sol = arm.kin.solve(targets, np.clip(seeds, arm.lower, arm.upper), cfg.ik.nullspace_gain)
        ok = sol.success
        sols = _unwrap_from(prev, sol.actuators[:int(np.argmin(ok)) if not ok.all() else len(ok)])
        inside = (sols >= arm.lower - 1e-12).all(1) & (sols <= arm.upper + 1e-12).all(1)
        return sols[:int(np.argmin(inside)) if not inside.all() else len(inside)]

    def cold_start(j0: int, current: np.ndarray, avoid: np.ndarray | None) -> tuple[np.ndarray, int] | None:
        """A fresh IK branch on the first of a few waypoints from j0 that IK can solve (the table's edge is a
        few cells generous), from the workspace-table seeds. Of the distinct solutions (not ``avoid``'s
        branch) keep the one whose warm continuation follows the ray furthest over a short lookahead (some
        branches run into a joint limit within millimetres), then the least motor motion from ``current``."""
        for j in range(j0, min(j0 + START_TRIES, last + 1)):
            target = t_grid[j] * ray
            cands = arm.ws.seed_candidates(target[None], SEED_CANDIDATES)[0]
            sol = arm.kin.solve(np.repeat(target[None], len(cands), 0), cands)
            ok = _nearest_turn(current, sol.actuators[sol.success], arm.lower, arm.upper)
            ok = ok[np.isfinite(ok).all(1)]
            if avoid is not None and len(ok):
                ok = ok[_motion_cost(avoid[None], ok, cfg) > BRANCH_SEPARATION_S]
            if len(ok) == 0:
                continue
            ahead = np.arange(j + 1, min(j + 1 + LOOKAHEAD_WAYPOINTS, last + 1))
            prefix = np.zeros(len(ok))
            if len(ahead):
                look = arm.kin.solve(np.tile(t_grid[ahead, None] * ray[None], (len(ok), 1)),
                                     np.repeat(ok, len(ahead), 0), cfg.ik.nullspace_gain)
                prefix = np.cumprod(look.success.reshape(len(ok), len(ahead)), axis=1).sum(1)
            if avoid is not None and prefix.max() == 0:
                continue
            order = np.lexsort((_motion_cost(current[None], ok, cfg), -prefix))
            return ok[order[0]], j
        return None

    def move_to(a_from: np.ndarray, a_to: np.ndarray) -> None:
        """Retract to the channel, turn the tubes (the tip does not move while retracted), extend to a_to."""
        pulled = np.array([a_from[0], 0.0, a_from[2], 0.0])
        turned = np.array([a_to[0], 0.0, a_to[2], 0.0])
        n_in = int(np.ceil(max(a_from[1], a_from[3]) / APPROACH_NODE_M)) + 1
        n_out = int(np.ceil(max(a_to[1], a_to[3]) / APPROACH_NODE_M)) + 1
        f_in, f_out = np.linspace(0.0, 1.0, n_in)[:, None], np.linspace(0.0, 1.0, n_out)[:, None]
        nodes = np.concatenate([a_from + f_in * (pulled - a_from), turned + f_out * (a_to - turned)])
        a_s, pn_s, pt_s = _expand(nodes, arm.nominal_tip(nodes), arm.true_tip(nodes),
                                  cfg.speeds.approach_speed_m_s, cfg)
        trace.add(a_s, pn_s, pt_s, approach=True)

    found = cold_start(first, home, None)
    if found is None:
        result.reason = "inverse kinematics found no solution for the start of the ray"
        return finish(result)
    start, first = found
    move_to(home, start)
    prev, chunk_start, reached, reapproaches = start, first, first, 0
    pending = start[None]
    while trace.outcome is None:
        # pending[0] is where the tip is; FK nodes between successive waypoints, then control samples
        dead_end = False
        if len(pending) > 1:
            f = np.linspace(0.0, 1.0, SUBNODES + 1)[1:]
            nodes = np.concatenate([pending[:1], (pending[:-1, None] + f[None, :, None]
                                                  * (pending[1:, None] - pending[:-1, None])).reshape(-1, 4)])
            tip_nom = arm.nominal_tip(nodes)
            along = tip_nom @ ray
            cross = np.linalg.norm(tip_nom - along[:, None] * ray[None], axis=1)
            off = np.nonzero(cross > p.max_cross_track_m)[0]
            if len(off):
                # the solutions jump off the ray here: keep the part before it and re-solve the rest
                # warm from its end (or re-approach on another branch if even the next waypoint fails)
                keep = (int(off[0]) - 1) // SUBNODES
                nodes, pending = nodes[:keep * SUBNODES + 1], pending[:keep + 1]
                tip_nom = tip_nom[:len(nodes)]
                dead_end = keep == 0
            if len(nodes) > 1:
                a_s, pn_s, pt_s = _expand(nodes, tip_nom, arm.true_tip(nodes), cfg.speeds.trace_speed_m_s, cfg)
                trace.add(a_s, pn_s, pt_s)
            reached = chunk_start + len(pending) - 1
            if trace.outcome is not None:
                break
        if reached >= last:
            break
        prev, chunk_start = pending[-1], reached
        idx = np.arange(reached, min(reached + CHUNK_WAYPOINTS, last + 1))
        velocity = pending[-1] - pending[-2] if len(pending) > 1 else np.zeros(4)
        nxt = np.zeros((0, 4)) if dead_end else solve_chunk(idx[1:], prev, velocity)
        if len(nxt) == 0:
            # this branch ends here (joint limit / workspace edge): retract and re-approach the ray
            # one waypoint further on another branch, as an operator would
            found = cold_start(reached + 1, prev, prev) if reapproaches < MAX_REAPPROACHES else None
            if found is None:
                last = reached
                break
            reapproaches += 1
            start, j = found
            move_to(prev, start)
            if trace.outcome is not None:
                break
            prev, chunk_start, reached = start, j, j
            pending = start[None]
            continue
        pending = np.concatenate([prev[None], nxt])

    end = trace.outcome[2] if trace.outcome is not None else None
    a, p_nom, p_true, sd, sig, times = trace.arrays(end)
    if not within_joint_limits(a, arm.lower, arm.upper):
        raise RuntimeError("internal error: a commanded actuator left the joint limits")
    result.actuators, result.commanded_tip_m, result.tip_path_m = a, p_nom, p_true
    result.signal_pf, result.time_s, result.tare_pf = sig, times, tare
    result.max_penetration_m = penetration_m(sd)
    stop_a = a[-1] if len(a) else home
    retract_s = max(stop_a[1], stop_a[3]) / cfg.speeds.translation_m_s
    result.duration_s = float((times[-1] if len(times) else 0.0) + retract_s)
    arm.rotations = np.array([stop_a[0], stop_a[2]])
    if trace.outcome is None:
        depth_end = t_grid[min(reached, len(t_grid) - 1)] * ray[2]
        if t_grid[reached] >= p.max_range_m - 1e-9:
            result.status = "no_contact"
            result.reason = f"no tissue within {p.max_range_m * 1e3:.0f} mm along the ray"
        else:
            result.status = "unreachable"
            result.reason = f"the ray leaves the arm's workspace at depth {depth_end * 1e3:.1f} mm before contact"
        return finish(result)
    status, reason, _ = trace.outcome
    result.status, result.reason = status, reason
    if status != "contact":
        return finish(result)
    det = detect_contact(sig, tare, cfg.sensor)
    c = det.contact
    result.true_contact_m = p_true[c]
    if trace.in_approach(c):
        # the tip met tissue on its way to the ray: a real touch, but not of this pixel's ray
        result.status = "unreachable"
        result.reason = ("tissue felt on the approach, before the tip reached the ray (the tissue on this ray "
                         "is nearer than the arm can bend to)")
        return finish(result)
    measured = arm.read_encoders(a[c], rng)
    sensed = arm.nominal_tip(measured)[0]
    uv_m, z = camera.project(sensed[None])
    result.sensed_point_m = sensed
    result.measured_uv = (float(uv_m[0, 0]), float(uv_m[0, 1]))
    result.depth_m = float(z[0])
    result.gt_depth_m = ground_truth_depth(scene, camera, uv_m[0]) if np.isfinite(uv_m).all() else math.nan
    return finish(result)


class ArmTouch:
    """``touch(pixel) -> (u, v, depth_m) | None`` for the benchmark's ``--probe arm`` mode.

    Built from (scene, camera, arm config, rng): one simulated arm probes every requested pixel in turn
    (tube rotations carry over, as on the real robot). It returns the re-projected measured pixel and depth
    on contact, and None on any failure (unreachable, no contact, safety stop, or a sensed point that
    re-projects outside the image); every ProbeResult is kept in ``results`` so the benchmark can count
    failures against the strategy's budget and report them.
    """

    def __init__(self, scene, camera: PinholeCamera, cfg: ArmConfig | None = None,
                 rng: np.random.Generator | None = None):
        self.scene, self.camera = scene, camera
        self.rng = rng if rng is not None else np.random.default_rng()
        self.arm = SimulatedArm(cfg, self.rng)
        self.results: list[ProbeResult] = []

    def __call__(self, pixel: Sequence[float]) -> tuple[float, float, float] | None:
        res = probe(self.scene, self.camera, pixel, arm=self.arm, rng=self.rng)
        self.results.append(res)
        if res.status != "contact" or res.measured_uv is None:
            return None
        if not self.camera.contains(np.asarray(res.measured_uv)[None])[0]:
            return None
        return res.measured_uv[0], res.measured_uv[1], res.depth_m

    def many(self, frame, pixels: np.ndarray) -> np.ndarray:
        """The benchmark core's TouchFn form: (n, 2) pixels -> (n, 3) (u, v, depth_m), NaN rows on failure.

        ``frame`` is accepted for that signature and unused (the scene given at construction is probed).
        """
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        out = np.full((len(px), 3), np.nan)
        for i, p in enumerate(px):
            got = self(p)
            if got is not None:
                out[i] = got
        return out


def make_touch(scene, camera: PinholeCamera, cfg: ArmConfig | None = None,
               rng: np.random.Generator | None = None) -> ArmTouch:
    """The benchmark's touch callable backed by the simulated arm (see ArmTouch)."""
    return ArmTouch(scene, camera, cfg, rng)

