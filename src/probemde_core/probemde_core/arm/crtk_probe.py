"""One probe of a target's camera ray on a CRTK arm (the CRTK arm driver's core, no ROS): tare the contact signal where
the arm is, ``move_cp`` onto the ray (APPROACHES), trace it with small ``servo_cp`` steps until contact, read the tip
from ``measured_cp``, then back off along the ray. ``RayProbe.update`` is called once per control period with the
device's latest reading and returns the command to send; its ``outcome`` is set when the probe is over.

The driver enforces the safety limits itself, whatever the device does: the commanded tip goes at most
``max_advance_after_crossing_m`` past where the signal first crossed its threshold, a measured tip more than
``max_penetration_m`` past that point (the device overshot) or more than ``tracking_tolerance_m`` off its setpoint is
a safety stop, and a silent device (no reading for ``watchdog_s``), one that reports a fault, or a probe that takes
longer than ``timeout_s`` is a device fault. Where the robot reports its joints (measured_js) and its model is the
arm config's, the nominal tube body is checked against the tissue map on every reading as the simulated arms check it
(arm/body.py). A device fault holds the device where it is; a safety stop backs off.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import PinholeCamera
from ..errors import ProbeMDEError
from .arm_config import ArmConfig, SensorConfig
from .body import Tissue, carved_penetration_m, controller_limit_m
from .probe import SimulatedArm, surface_point_m
from .servo_arm import Rigid
from .workspace import arm_workspace, ray_samples_m, trace_start

#: outcomes of a probe on a CRTK arm: the simulated arm's (arm.probe.STATUSES) and a device fault
DEVICE_FAULT = "device_fault"
#: how the contact signal is read: a capacitance in pF (tared, threshold and debounce as the arm config's sensor) or
#: a contact flag (true on contact, debounced the same)
CONTACT_TYPES = ("capacitance", "flag")
#: transits: back to the arm's retracted tip after every probe ('channel'), or stay backed off at the standoff
TRANSITS = ("channel", "direct")
#: approaches: one move_cp to the slow trace's start, the standoff in front of the predicted depth (as the simulated
#: arms; tissue met on the way: back, and along the ray instead), or one to the ray's first reachable point near the
#: lens, then servo steps along the ray (free space, the camera sees through it) at the approach speed
APPROACHES = ("standoff", "ray")
MOVE, SERVO, HOLD = "move_cp", "servo_cp", "hold"
#: consecutive readings within ``arrive_tolerance_m`` of a move's goal that count as arrived
ARRIVE_READINGS = 3
#: the ray is entered this many waypoints (probing.waypoint_spacing_m) past its first reachable one
ENTRY_WAYPOINTS = 2
#: a move_cp must arrive within this many times its straight line at the approach speed, plus a margin [s]
MOVE_TIME_FACTOR, MOVE_MARGIN_S = 4.0, 2.0
#: the tip's speed is measured over at least this long (encoder noise makes the speed between two readings noisy)
SPEED_WINDOW_S = 0.05


@dataclass(frozen=True)
class TraceLimits:
    """The driver's limits and pace on one arm (SI units)."""

    step_m: float                       # servo step along the ray per control period (trace speed / rate)
    control_rate_hz: float
    max_speed_m_s: float                # the fastest a measured tip may move; faster is a device fault
    max_penetration_m: float            # measured tip past the first crossing along the ray: a safety stop
    max_advance_after_crossing_m: float
    tracking_tolerance_m: float         # measured tip this far off the servo setpoint: a safety stop
    arrive_tolerance_m: float           # a move_cp has arrived when the measured tip is this close to its goal
    timeout_s: float                    # one probe, approach and back-off included
    watchdog_s: float                   # longest a device may stay silent while it is driven
    approach: str = "standoff"          # APPROACHES: move_cp to the trace's start, or enter the ray near the lens
    approach_speed_m_s: float = 0.005   # tip speed of moves and of servo steps outside the slow trace
    standoff_m: float = 0.003           # the slow trace starts this far in front of the surface
    contact_type: str = "capacitance"
    transit: str = "channel"

    @property
    def approach_step_m(self) -> float:
        return self.approach_speed_m_s / self.control_rate_hz

    def __post_init__(self) -> None:
        for name in ("step_m", "control_rate_hz", "max_speed_m_s", "max_penetration_m", "max_advance_after_crossing_m",
                     "tracking_tolerance_m", "arrive_tolerance_m", "timeout_s", "watchdog_s", "approach_speed_m_s",
                     "standoff_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ProbeMDEError(f"CRTK driver limit {name} = {value!r} must be a finite positive number")
        if self.step_m * self.control_rate_hz > self.max_speed_m_s:
            raise ProbeMDEError(f"a servo step of {self.step_m * 1e3:g} mm at {self.control_rate_hz:g} Hz moves the "
                                f"tip at {self.step_m * self.control_rate_hz * 1e3:g} mm/s, faster than max_speed_m_s "
                                f"({self.max_speed_m_s * 1e3:g} mm/s)")
        if self.contact_type not in CONTACT_TYPES:
            raise ProbeMDEError(f"contact_type '{self.contact_type}' is not one of {', '.join(CONTACT_TYPES)}")
        if self.approach not in APPROACHES:
            raise ProbeMDEError(f"approach '{self.approach}' is not one of {', '.join(APPROACHES)}")
        if self.transit not in TRANSITS:
            raise ProbeMDEError(f"transit '{self.transit}' is not one of {', '.join(TRANSITS)}")


def default_limits(cfg: ArmConfig, control_rate_hz: float, **changes) -> TraceLimits:
    """The arm config's limits and pace: its trace speed at ``control_rate_hz``, its safety section."""
    s = cfg.safety
    values = dict(step_m=cfg.speeds.trace_speed_m_s / control_rate_hz, control_rate_hz=control_rate_hz,
                  max_speed_m_s=max(cfg.speeds.approach_speed_m_s, cfg.speeds.trace_speed_m_s) * 4.0,
                  max_penetration_m=s.max_penetration_m, max_advance_after_crossing_m=s.max_advance_after_crossing_m,
                  tracking_tolerance_m=0.0005, arrive_tolerance_m=0.0001, timeout_s=cfg.probing.max_duration_s,
                  watchdog_s=0.5, approach_speed_m_s=cfg.speeds.approach_speed_m_s, standoff_m=cfg.probing.standoff_m)
    values.update(changes)
    return TraceLimits(**values)


@dataclass(frozen=True)
class Reading:
    """The device's latest state: tip (3,) in its base frame (measured_cp), the contact signal, when it came
    (monotonic s), its fault ('' when it reports none) and its joints (measured_js)."""

    tip_base_m: np.ndarray
    signal: float
    stamp_s: float
    fault: str = ""
    actuators: np.ndarray | None = None     # measured_js: the four actuators, where the body is checked


@dataclass
class ProbeOutcome:
    status: str                         # contact | unreachable | no_contact | safety_stop | device_fault
    reason: str = ""
    safety_stop: str = ""               # 'tip' on a safety stop
    tip_m: np.ndarray | None = None     # the measured tip at contact, camera_optical
    duration_s: float = 0.0


class ContactRule:
    """Threshold and debounce of the contact signal (the simulated sensor's rule, arm.contact.detect_contact)."""

    def __init__(self, sensor: SensorConfig, contact_type: str):
        self.sensor, self.flag = sensor, contact_type == "flag"
        self.tare_pf = math.nan
        self._tare: list[float] = []

    @property
    def tared(self) -> bool:
        return self.flag or math.isfinite(self.tare_pf)

    def add_tare(self, value: float) -> None:
        self._tare.append(float(value))
        if len(self._tare) >= self.sensor.tare_samples:
            self.tare_pf = float(np.mean(self._tare))

    def above(self, value: float) -> bool:
        if self.flag:
            return bool(value)
        return value > self.tare_pf + self.sensor.threshold_pf


class BodyCheck:
    """The nominal tube body of the measured joints against the tissue map, as the simulated arms check it
    (arm/body.py): its deepest press (m), less what the tip has shown to be free along its ray (the map is wrong
    there)."""

    def __init__(self, arm: SimulatedArm, tissue: Tissue, ray: np.ndarray):
        self.arm, self.tissue, self.ray = arm, tissue, np.asarray(ray, dtype=np.float64)
        self.limit_m = controller_limit_m(arm.cfg)
        self.free_to_m, self.map_wrong = 0.0, False

    def press_m(self, actuators: np.ndarray, tip_cam_m: np.ndarray) -> float:
        cfg = self.arm.cfg
        along = float(tip_cam_m @ self.ray)
        on_ray = np.linalg.norm(tip_cam_m - along * self.ray) <= 2 * cfg.probing.max_cross_track_m
        inside = float(np.asarray(self.tissue.signed_distance(tip_cam_m[None]))[0])
        self.map_wrong |= bool(on_ray and inside < -cfg.safety.max_penetration_m)
        if on_ray:
            self.free_to_m = max(self.free_to_m, along)
        free_to = np.array([self.free_to_m if self.map_wrong else 0.0])
        points, radii = self.arm.nominal_body(np.asarray(actuators, dtype=np.float64)[None])
        return float(carved_penetration_m(points, radii, self.tissue, self.ray, free_to, cfg.safety.free_radius_m)[0])


class RayProbe:
    """One target: ``ray`` (3,) unit direction in camera_optical, traced from ``start_t_m`` to ``end_t_m`` along it;
    ``end_reason`` says why the trace ends there if no contact comes (no_contact or unreachable, with its reason).
    ``base``: the arm base's pose in camera_optical (hand-eye calibration); ``home_base_m``: the retracted tip."""

    def __init__(self, ray: np.ndarray, entry_t_m: float, start_t_m: float, end_t_m: float,
                 end_reason: tuple[str, str], base: Rigid, home_base_m: np.ndarray, sensor: SensorConfig,
                 limits: TraceLimits, now_s: float, body: BodyCheck | None = None):
        self.ray = np.asarray(ray, dtype=np.float64) / np.linalg.norm(ray)
        self.entry_t, self.start_t = float(entry_t_m), max(float(start_t_m), float(entry_t_m))
        self.end_t, self.end_reason = float(end_t_m), end_reason
        self.move_deadline = math.inf           # when the move in progress must have arrived
        self.straight = False                   # the approach's goal is the trace's start (not the ray's entry)
        self.tried_straight = self.tried_ray = False
        self.body = body                        # the tube body's check, where the joints are measured
        self.base, self.home = base, np.asarray(home_base_m, dtype=np.float64)
        self.limits = limits
        self.rule = ContactRule(sensor, limits.contact_type)
        self.debounce = sensor.debounce_samples
        self.t0 = now_s
        self.phase = "tare"
        self.t = self.start_t                   # commanded distance along the ray
        self.goal: np.ndarray | None = None     # the goal of the move in progress (base frame)
        self.arrived = 0
        self.crossing_t: float | None = None    # where the signal first crossed the threshold
        self.run: list[np.ndarray] = []         # measured tips of the current run of readings above threshold
        self.last_tip: tuple[np.ndarray, float] | None = None
        self.result: ProbeOutcome | None = None  # what the trace found (set before the back-off)
        self.outcome: ProbeOutcome | None = None

    def point_base(self, t: float) -> np.ndarray:
        return self.base.to_child(self.ray * t)

    def update(self, now_s: float, reading: Reading | None) -> tuple[str, np.ndarray | None] | None:
        """The command for this control period ((kind, tip setpoint in the base frame) or None); sets ``outcome``
        when the probe is over."""
        if self.outcome is not None:
            return None
        lim = self.limits
        fault = self._device_problem(now_s, reading)
        if fault:
            return self._stop(now_s, DEVICE_FAULT, fault)
        if now_s - self.t0 > lim.timeout_s:
            return self._stop(now_s, DEVICE_FAULT, f"the probe took longer than {lim.timeout_s:g} s")
        if reading is None:
            return None                         # the first reading has not come yet
        if self.body is not None and self.phase != "tare" and self.result is None:
            if reading.actuators is None:
                return self._stop(now_s, DEVICE_FAULT, "no measured_js for the tube body's check")
            press = self.body.press_m(reading.actuators, self.base.to_parent(reading.tip_base_m))
            if press > self.body.limit_m:
                return self._stop(now_s, "safety_stop", f"the tube body presses {press * 1e3:.2f} mm into tissue (the "
                                  f"controller's limit: {self.body.limit_m * 1e3:.2f} mm)", "body")
        if self.phase == "tare":
            self.rule.add_tare(reading.signal)
            if not self.rule.tared:
                return None
            self.phase = "approach"
            if self.limits.approach == "standoff" and self.start_t > self.entry_t:
                self.straight = self.tried_straight = True    # like the simulated arms: straight to the standoff
                return self._move(self.point_base(self.start_t), now_s)
            return self._move(self.point_base(self.entry_t), now_s)
        if self.phase in ("approach", "home", "rehome") and now_s > self.move_deadline:
            return self._stop(now_s, "unreachable" if self.phase == "approach" else DEVICE_FAULT,
                              "the arm did not reach its move_cp goal within "
                              f"{self.move_deadline - self.move_t0:.1f} s")
        if self.phase == "rehome":                # after tissue on the straight approach: the ray from its entry
            if self._arrived(reading):
                self.phase, self.straight = "approach", False
                return self._move(self.point_base(self.entry_t), now_s)
            return None
        if self.phase == "approach":
            if self.rule.above(reading.signal):
                if self.straight and not self.tried_ray:   # nearer than predicted: back, and along the ray instead
                    self.tried_ray, self.phase = True, "rehome"
                    return self._move(self.home, now_s)
                return self._stop(now_s, "unreachable", "tissue felt on the approach, before the tip reached the ray "
                                  "(tissue between the arm and the ray's first reachable point)")
            if self._arrived(reading):
                self.phase, self.t = ("trace", self.start_t) if self.straight else ("glide", self.entry_t)
            return None
        if self.phase in ("glide", "reverse"):  # along the ray at approach speed to the standoff: free space
            return self._glide(now_s, reading)
        if self.phase == "trace":
            return self._trace(now_s, reading)
        if self.phase == "retreat":             # back along the ray to where it entered it
            if self.t <= self.entry_t:
                if self.limits.transit == "channel":
                    self.phase = "home"
                    return self._move(self.home, now_s)
                return self._end(now_s)
            self.t = max(self.t - self.glide_step, self.entry_t)
            return SERVO, self.point_base(self.t)
        if self.phase == "home":
            if self._arrived(reading):
                return self._end(now_s)
            return None
        return None

    @property
    def glide_step(self) -> float:
        """Servo step along the ray outside the slow trace: the approach speed's, at least the trace's."""
        return max(self.limits.step_m, self.limits.approach_step_m)

    def _end(self, now_s: float) -> None:
        self.outcome = self.result
        self.outcome.duration_s = now_s - self.t0
        return None

    def _glide(self, now_s: float, reading: Reading) -> tuple[str, np.ndarray] | None:
        """Servo steps at approach speed to the standoff; tissue met on the way (the prediction was too deep) sends
        the tip back a standoff from where it was met, and the slow trace starts there."""
        problem = self._tracking(reading)
        if problem and self.phase == "glide" and not self.tried_straight:
            # the pose the device entered the ray with cannot follow it (a joint limit): one move_cp straight to
            # the trace's start instead, a short move from a pose on the ray
            self.straight = self.tried_straight = True
            self.phase = "approach"
            return self._move(self.point_base(self.start_t), now_s)
        if problem:
            return self._stop(now_s, "safety_stop", problem, "tip")
        if self.rule.above(reading.signal):
            met = float(self.base.to_parent(reading.tip_base_m) @ self.ray)
            self.start_t = max(self.entry_t, met - self.limits.standoff_m)
            self.phase = "reverse"
        if self.phase == "reverse":
            if self.t <= self.start_t:
                self.phase = "trace"
                return None
            self.t = max(self.t - self.glide_step, self.start_t)
            return SERVO, self.point_base(self.t)
        if self.t >= self.start_t:
            self.phase = "trace"
            return None
        self.t = min(self.t + self.glide_step, self.start_t)
        return SERVO, self.point_base(self.t)

    def _tracking(self, reading: Reading) -> str:
        off = float(np.linalg.norm(reading.tip_base_m - self.point_base(self.t)))
        if off > self.limits.tracking_tolerance_m:
            return (f"the measured tip is {off * 1e3:.2f} mm off its setpoint (tracking_tolerance_m "
                    f"{self.limits.tracking_tolerance_m * 1e3:g} mm)")
        return ""

    def _device_problem(self, now_s: float, reading: Reading | None) -> str:
        if reading is None:
            return "" if now_s - self.t0 <= self.limits.watchdog_s else \
                f"no measured_cp within {self.limits.watchdog_s:g} s of the probe's start"
        if reading.fault:
            return f"the device reports a fault: {reading.fault}"
        silent_s = now_s - max(reading.stamp_s, self.t0)       # a reading from before the probe counts from its start
        if silent_s > self.limits.watchdog_s:
            return f"no measured_cp for {silent_s:.2f} s (watchdog {self.limits.watchdog_s:g} s)"
        if not np.isfinite(reading.tip_base_m).all():
            return "measured_cp is not finite"
        if self.last_tip is None or reading.stamp_s - self.last_tip[1] >= SPEED_WINDOW_S:
            if self.last_tip is not None:
                dt = reading.stamp_s - self.last_tip[1]
                speed = float(np.linalg.norm(reading.tip_base_m - self.last_tip[0])) / dt
                if speed > self.limits.max_speed_m_s:
                    return (f"the tip moved at {speed * 1e3:.1f} mm/s over {dt:.2f} s (max_speed_m_s "
                            f"{self.limits.max_speed_m_s * 1e3:g} mm/s)")
            self.last_tip = (np.asarray(reading.tip_base_m, dtype=np.float64), reading.stamp_s)
        return ""

    def _move(self, goal_base: np.ndarray, now_s: float) -> tuple[str, np.ndarray]:
        """move_cp to ``goal_base``; it must arrive within MOVE_TIME_FACTOR times its straight line at the
        approach speed, plus MOVE_MARGIN_S."""
        self.goal, self.arrived = np.asarray(goal_base, dtype=np.float64), 0
        self.heading_base = self.base.rotation.T @ self.ray     # the tip should go on along the ray
        here = self.last_tip[0] if self.last_tip is not None else self.goal
        self.move_t0 = now_s
        self.move_deadline = now_s + MOVE_MARGIN_S + MOVE_TIME_FACTOR * float(np.linalg.norm(self.goal - here)) / \
            self.limits.approach_speed_m_s
        return MOVE, self.goal

    def _arrived(self, reading: Reading) -> bool:
        near = float(np.linalg.norm(reading.tip_base_m - self.goal)) <= self.limits.arrive_tolerance_m
        self.arrived = self.arrived + 1 if near else 0
        return self.arrived >= ARRIVE_READINGS

    def _trace(self, now_s: float, reading: Reading) -> tuple[str, np.ndarray] | None:
        lim = self.limits
        tip_cam = self.base.to_parent(reading.tip_base_m)
        along = float(tip_cam @ self.ray)
        if self.crossing_t is not None and along > self.crossing_t + lim.max_penetration_m:
            return self._stop(now_s, "safety_stop", f"the measured tip went {(along - self.crossing_t) * 1e3:.2f} mm "
                              f"past the first contact (max_penetration_m {lim.max_penetration_m * 1e3:g} mm)",
                              safety_stop="tip")
        problem = self._tracking(reading)
        if problem:
            return self._stop(now_s, "safety_stop", problem, "tip")
        if self.rule.above(reading.signal):
            if self.crossing_t is None:
                self.crossing_t = along
            self.run.append(tip_cam)
            if len(self.run) >= self.debounce:
                self.result = ProbeOutcome("contact", tip_m=self.run[0])
                return self._backoff()
        else:
            self.run = []
        if self.crossing_t is not None and self.t + lim.step_m > self.crossing_t + lim.max_advance_after_crossing_m:
            # no further than max_advance past the first crossing: contact is confirmed by then, or it is a stop
            return self._stop(now_s, "safety_stop", "contact not confirmed within "
                              f"{lim.max_advance_after_crossing_m * 1e3:.2f} mm of the first crossing", "tip")
        if self.t + lim.step_m > self.end_t:
            self.result = ProbeOutcome(*self.end_reason)
            return self._backoff()
        self.t += lim.step_m
        return SERVO, self.point_base(self.t)

    def _backoff(self) -> tuple[str, np.ndarray] | None:
        """Retreat along the ray (the next update steps it)."""
        self.phase = "retreat"
        return None

    def _stop(self, now_s: float, status: str, reason: str, safety_stop: str = "") -> tuple[str, np.ndarray | None]:
        """End the probe: a device fault holds the device where it is and ends it now; a stop on the ray backs off
        along it, one before the tip is on the ray (a move) goes back to the retracted tip, before it ends."""
        if status == DEVICE_FAULT:
            self.outcome = ProbeOutcome(status, reason, duration_s=now_s - self.t0)
            return HOLD, None
        self.result = ProbeOutcome(status, reason, safety_stop=safety_stop)
        if self.phase in ("approach", "rehome"):    # off the ray: back the way it came
            self.phase = "home"
            return self._move(self.home, now_s)
        return self._backoff()


def ray_probe(camera: PinholeCamera, pixel: np.ndarray, cfg: ArmConfig, base: Rigid, home_base_m: np.ndarray,
              limits: TraceLimits, now_s: float, depth_m: float | None = None, *,
              body: tuple[SimulatedArm, Tissue] | None) -> RayProbe | ProbeOutcome:
    """The probe of one pixel's ray by the arm ``cfg`` (its nominal workspace): traced from probing.standoff_m in
    front of the predicted ``depth_m`` (z, m; None: from the ray's first reachable point) to where the ray leaves the
    workspace or probing.max_range_m; an unreachable outcome at once if no point of the ray is reachable. ``body``:
    the arm's nominal model and the tissue map its tube body is checked against (None: the robot's controller keeps
    the body safe, a choice the caller names)."""
    ray = camera.rays(np.asarray(pixel, dtype=np.float64).reshape(1, 2))[0]
    t = ray_samples_m(cfg)
    first, last = arm_workspace(cfg).ray_run(ray, t)
    if first < 0:
        return ProbeOutcome("unreachable", "no point of the ray lies in the arm's workspace")
    start = first
    if depth_m is not None and math.isfinite(depth_m) and depth_m > 0 and cfg.probing.standoff_m > 0:
        start = int(trace_start(first, last, t, depth_m / ray[2] - cfg.probing.standoff_m))
    if t[last] >= cfg.probing.max_range_m - 1e-9:
        end = ("no_contact", f"no tissue within {cfg.probing.max_range_m * 1e3:.0f} mm along the ray")
    else:
        end = ("unreachable", f"the ray leaves the arm's workspace at depth {t[last] * ray[2] * 1e3:.1f} mm before "
               "contact")
    entry = min(first + ENTRY_WAYPOINTS, start)   # the workspace table's edge is a few cells generous
    check = None if body is None else BodyCheck(body[0], body[1], ray)
    return RayProbe(ray, float(t[entry]), float(t[start]), float(t[last]), end, base, home_base_m, cfg.sensor,
                    limits, now_s, check)


def sensed_contact(outcome: ProbeOutcome, camera: PinholeCamera, cfg: ArmConfig) -> np.ndarray | None:
    """(x, y, z, u, v) of a contact as the measurements cloud carries it: the measured tip less the sensor's
    calibrated depth offset, re-projected; None without a contact."""
    if outcome.status != "contact" or outcome.tip_m is None:
        return None
    point = surface_point_m(outcome.tip_m, cfg.sensor.depth_offset_m)
    uv, _ = camera.project(point[None])
    return np.concatenate([point, uv[0]])
