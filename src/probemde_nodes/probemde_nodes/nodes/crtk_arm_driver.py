"""CRTK arm driver: probes our targets with a robot that speaks CRTK (a Virtuoso's /ves/left and /ves/right, a
dVRK-style continuum robot, or the simulated CRTK device, nodes/sim_crtk_arm.py) and answers on the measurements
contract exactly as the simulated arm driver does (target_driver.py: the same map checks, refusals, cancels, status).

Each target goes to an arm whose nominal workspace (its URDF and config) reaches its ray. Per probe (arm/crtk_probe.py):
tare the contact signal where the arm is, ``move_cp`` to probing.standoff_m in front of the predicted depth on the
ray, ``servo_cp`` steps along the ray at the config's trace speed until the signal reads contact (debounced), the tip
from ``measured_cp`` less the sensor's depth offset as the contact, then back off (and retract, with transit
'channel'). The arm base's pose in the camera frame is the hand-eye calibration ``hand_eye.<arm>`` (default: the
URDF's). The driver enforces the penetration, speed, tracking, timeout and watchdog limits itself, checks the nominal
tube body of ``measured_js`` against the tissue map as the simulated arms do (``body_check``), holds the device on
any fault, and names every outcome in its status (contact, unreachable, no_contact, safety_stop, device_fault).
"""
from __future__ import annotations

import time

import numpy as np
import torch
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64, String

from probemde_core.arm.crtk_probe import DEVICE_FAULT, HOLD, MOVE, TRANSITS, ProbeOutcome, RayProbe, \
    Reading, TraceLimits, default_limits, ray_probe, sensed_contact
from probemde_core.arm.probe import SimulatedArm
from probemde_core.arm.servo_arm import Rigid, heading_quaternion, nominal_camera_from_base
from probemde_core.arm.tissue_map import StampedMap
from probemde_core.arm.urdf import base_link
from probemde_core.arm.workspace import assign_arms
from probemde_core.errors import ProbeMDEError
from probemde_core.wire.contract import CRTK_ARM_DRIVER, PHASE_PROBING
from probemde_core.wire.crtk import ACTUATOR_NAMES, CAPACITANCE_SUFFIX, FAULT, crtk_topic

from ..conversions import pose_stamped, pose_to_numpy
from ..node_util import declare, declare_crtk_namespaces, run_node
from ..target_driver import BUSY, CANCELLED, REFUSED, TargetDriver

#: commands: reliable, the latest only; readings: best-effort, so a reliable or best-effort device matches
COMMAND_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
READING_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


class DeviceBatch:
    """A batch on the CRTK arms: its targets probed one after another, one control period per ``step``."""

    def __init__(self, driver: CrtkArmDriver, pixels: np.ndarray, assigned: np.ndarray, depth_m: np.ndarray, tissue):
        self.driver, self.pixels, self.assigned, self.depth_m, self.tissue = driver, pixels, assigned, depth_m, tissue
        self.order = [int(i) for k in range(len(driver.cfgs)) for i in np.nonzero(assigned == k)[0]]
        self.results: list[ProbeOutcome | None] = [None] * len(pixels)
        self.contact_rows: dict[int, np.ndarray] = {}
        self.next = 0                          # index into order of the probe under way (or the next)
        self.probe: RayProbe | None = None

    @property
    def unprobed(self) -> int:
        return len(self.order) - self.next

    def step(self):
        """BUSY while a probe is under way, (target, arm, outcome) when one ends, None when all have."""
        d = self.driver
        if self.probe is None:
            if self.next >= len(self.order):
                return None
            i = self.order[self.next]
            k = int(self.assigned[i])
            started = ray_probe(d.camera, self.pixels[i], d.cfgs[k], d.bases[k], d.homes[k], d.trace_limits[k],
                                time.monotonic(), float(self.depth_m[i]),
                                body=(d.models[k], self.tissue) if d.body_check else None)
            if isinstance(started, ProbeOutcome):
                return self._done(i, k, started)
            self.probe = started
        i = self.order[self.next]
        k = int(self.assigned[i])
        phase = self.probe.phase
        command = self.probe.update(time.monotonic(), d.readings[k])
        if command is not None:
            d.send(k, *command, heading_base=self.probe.heading_base if command[0] == MOVE else None)
        if self.probe.phase != phase:
            d.get_logger().debug(f"target {i} on {d.namespaces[k]}: {phase} -> {self.probe.phase}")
        if self.probe.outcome is None:
            return BUSY
        outcome, self.probe = self.probe.outcome, None
        return self._done(i, k, outcome)

    def _done(self, i: int, k: int, outcome: ProbeOutcome):
        self.results[i] = outcome
        self.next += 1
        row = sensed_contact(outcome, self.driver.camera, self.driver.cfgs[k])
        if row is not None:
            self.contact_rows[i] = row
        return i, k, outcome

    def contacts(self) -> np.ndarray:
        """(k, 5) x, y, z, u, v of the contacts so far, in the order of their targets."""
        rows = [self.contact_rows[i] for i in sorted(self.contact_rows)]
        return np.reshape(np.asarray(rows, dtype=np.float64), (-1, 5))


class CrtkArmDriver(TargetDriver):
    def __init__(self) -> None:
        super().__init__(CRTK_ARM_DRIVER, "the arms of the CRTK robot (default: the right and the left arm): their "
                         "URDF and config give each arm's workspace, trace speed, sensor and safety limits")
        rate = declare(self, "rate_hz", 200.0, "control rate: servo_cp steps per second [Hz]", (1.0, 2000.0))
        self.set_step_period(1.0 / rate)
        self.namespaces = namespaces = declare_crtk_namespaces(self, self.cfgs)
        contact_type = declare(self, "contact_type", "capacitance", "the contact signal: 'capacitance' "
                               "(std_msgs/Float64 in pF; tared, threshold and debounce of the arm config's sensor) or "
                               "'flag' (std_msgs/Bool, true on contact)")   # checked with the limits below
        contact_suffix = declare(self, "contact_topic", CAPACITANCE_SUFFIX, "the contact signal's topic under each "
                                 "arm's namespace")
        transit = declare(self, "transit", "channel", f"after each probe: {' or '.join(TRANSITS)} (back into the "
                          "channel, or stay backed off at the standoff)")
        trace_speed = declare(self, "trace_speed_m_s", 0.0, "tip speed along the ray while feeling for tissue [m/s] "
                              "(0: the arm config's)", (0.0, 0.05))
        approach = declare(self, "approach", "standoff", "how each probe gets onto its ray: 'standoff' (one move_cp to "
                           "probing.standoff_m in front of the predicted depth, as the simulated arms; along the ray "
                           "instead where tissue is met on the way) or 'ray' (one to the ray's first reachable point "
                           "near the lens, then servo steps along the ray)")
        overrides = dict(
            transit=transit, contact_type=contact_type, approach=approach,
            timeout_s=declare(self, "probe_timeout_s", 0.0, "a probe that takes longer is a device fault [s] "
                              "(0: the arm config's probing.max_duration_s)", (0.0, 3600.0)),
            watchdog_s=declare(self, "watchdog_s", 0.5, "longest the device may leave measured_cp unsent while it "
                               "is driven [s]", (0.01, 60.0)),
            max_speed_m_s=declare(self, "max_speed_m_s", 0.0, "a measured tip faster than this is a device fault "
                                  "[m/s] (0: four times the config's fastest tip speed)", (0.0, 1.0)),
            tracking_tolerance_m=declare(self, "tracking_tolerance_m", 0.0005, "a measured tip this far off its "
                                         "servo setpoint is a safety stop [m]", (1e-6, 0.01)))
        self.trace_limits: list[TraceLimits] = []
        for cfg in self.cfgs:
            changes = {k: v for k, v in overrides.items() if not (isinstance(v, float) and v == 0.0)}
            if trace_speed > 0:
                changes["step_m"] = trace_speed / rate
            self.trace_limits.append(default_limits(cfg, rate, **changes))
        self.models = [SimulatedArm(c, np.random.default_rng(0)) for c in self.cfgs]   # nominal models only
        self.bases: list[Rigid] = []
        for cfg, model in zip(self.cfgs, self.models):
            pose = declare(self, f"hand_eye.{cfg.name}", [0.0], f"the {cfg.name} arm base's pose in camera_optical, "
                           "[x, y, z, qx, qy, qz, qw] (m; a hand-eye calibration); [0.0]: the URDF's")
            try:
                self.bases.append(nominal_camera_from_base(model) if list(pose) == [0.0] else Rigid.from_xyz_quat(pose))
            except ValueError as exc:
                raise ProbeMDEError(f"parameter hand_eye.{cfg.name}: {exc}") from None
        self.body_check = declare(self, "body_check", True, "check the nominal tube body of measured_js against the "
                                  "tissue map on every reading, as the simulated arms do (needs measured_js with the "
                                  "arm config's four actuators; false: the robot's controller keeps the body safe)")
        self.homes = [b.to_child(a.nominal_tip(a.home()))[0] for a, b in zip(self.models, self.bases)]
        self.readings: list[Reading | None] = [None] * len(self.cfgs)
        self._tips: list[tuple[np.ndarray, float] | None] = [None] * len(self.cfgs)
        self._signals: list[float | None] = [None] * len(self.cfgs)
        self._states = [""] * len(self.cfgs)
        self._joints: list[np.ndarray | None] = [None] * len(self.cfgs)
        self.pubs = []
        signal_type = Bool if contact_type == "flag" else Float64
        for k, (cfg, ns) in enumerate(zip(self.cfgs, namespaces)):
            t = lambda s, ns=ns: crtk_topic(ns, s)  # noqa: E731
            self.pubs.append({MOVE: self.create_publisher(PoseStamped, t("move_cp"), COMMAND_QOS),
                              "servo_cp": self.create_publisher(PoseStamped, t("servo_cp"), COMMAND_QOS),
                              HOLD: self.create_publisher(Empty, t("hold"), COMMAND_QOS)})
            self.create_subscription(PoseStamped, t("measured_cp"), lambda m, k=k: self.on_measured(k, m), READING_QOS)
            self.create_subscription(signal_type, t(contact_suffix), lambda m, k=k: self.on_signal(k, m), READING_QOS)
            self.create_subscription(String, t("operating_state"), lambda m, k=k: self.on_state(k, m), READING_QOS)
            self.create_subscription(JointState, t("measured_js"), lambda m, k=k: self.on_joints(k, m), READING_QOS)
        self.get_logger().info(f"CRTK arms: {', '.join(f'{c.name} on {ns}' for c, ns in zip(self.cfgs, namespaces))}")
        self.waiting()

    # ------------------------------------------------------------------ the device
    def missing(self) -> list[str]:
        """Targets wait until every arm has reported once (later silence is a device fault, its watchdog's)."""
        what = "measured_cp, measured_js and contact signal" if self.body_check else "measured_cp and contact signal"
        return [f"{what} of {ns}" for ns, r in zip(self.namespaces, self.readings) if r is None]

    def on_measured(self, k: int, msg: PoseStamped) -> None:
        try:
            self._tips[k] = pose_to_numpy(msg), time.monotonic()
        except ValueError as exc:
            self.warn(f"{self.namespaces[k]}: ignoring measured_cp: {exc}")
            return
        self._update_reading(k)

    def on_joints(self, k: int, msg: JointState) -> None:
        """The four actuators by name (the arm's link prefix + ACTUATOR_NAMES); others are ignored."""
        names = [self.cfgs[k].link_prefix + n for n in ACTUATOR_NAMES]
        where = {n: i for i, n in enumerate(msg.name)}
        if not all(n in where and where[n] < len(msg.position) for n in names):
            self.warn(f"{self.namespaces[k]}: measured_js lacks {', '.join(n for n in names if n not in where)}")
            return
        q = np.array([msg.position[where[n]] for n in names], dtype=np.float64)
        if np.isfinite(q).all():
            self._joints[k] = q

    def on_signal(self, k: int, msg) -> None:
        self._signals[k] = float(msg.data)
        self._update_reading(k)

    def on_state(self, k: int, msg: String) -> None:
        self._states[k] = msg.data.strip().upper()
        self._update_reading(k)

    def _update_reading(self, k: int) -> None:
        if self._tips[k] is None or self._signals[k] is None or (self.body_check and self._joints[k] is None):
            return
        tip, stamp = self._tips[k]
        fault = f"operating state {FAULT}" if self._states[k] == FAULT else ""
        first = self.readings[k] is None
        self.readings[k] = Reading(tip, self._signals[k], stamp, fault, self._joints[k])
        if first:
            self.answer_pending()              # targets may wait for this arm's first reading

    def send(self, k: int, kind: str, point_base_m: np.ndarray | None, heading_base: np.ndarray | None = None) -> None:
        """A command to arm k: move_cp / servo_cp to a tip position in its base frame (a move's orientation: z along
        the ray it enters, the way the tip goes on), or hold."""
        if kind == HOLD:
            self.pubs[k][HOLD].publish(Empty())
            return
        orientation = heading_quaternion(heading_base) if heading_base is not None else (0.0, 0.0, 0.0, 1.0)
        self.pubs[k][kind].publish(pose_stamped(point_base_m, base_link(self.cfgs[k]),
                                                self.get_clock().now().to_msg(), orientation))

    # ------------------------------------------------------------------ batches
    def start_batch(self, pixels: np.ndarray, tissue, tissue_map: StampedMap) -> DeviceBatch:
        assigned = assign_arms(self.camera, pixels, self.cfgs, tissue=tissue)
        return DeviceBatch(self, pixels, assigned, tissue.depth_at(pixels, self.camera), tissue)

    def probed(self, index: int, arm_index: int, outcome: ProbeOutcome) -> None:
        self.count(outcome.status)
        self.simulated_s += outcome.duration_s
        if outcome.status == DEVICE_FAULT:
            self.fault = f"{self.namespaces[arm_index]}: {outcome.reason}"
            self.get_logger().error(f"device fault on {self.namespaces[arm_index]}: {outcome.reason}; device held")
            self._refuse_rest_on(arm_index)
        elif outcome.status == "safety_stop":
            self.get_logger().warning(f"safety stop on {self.namespaces[arm_index]}: {outcome.reason}")
        self.publish_status(PHASE_PROBING)

    def cancel(self, why: str) -> None:
        """A newer batch or a stop: the probe under way ends first (its back-off is the next safe point: the tip is
        not left in tissue), the batch's other targets are cancelled at once."""
        batch = self.batch
        if batch is None or batch.probe is None:
            super().cancel(why)
            return
        left = batch.unprobed - 1
        if left:
            batch.order = batch.order[:batch.next + 1]
            self.count(CANCELLED, left)
            self.get_logger().warning(f"batch cancelled with {left} of {len(batch.results)} targets unprobed, after "
                                      f"the probe under way: {why}")

    def _refuse_rest_on(self, k: int) -> None:
        """After a device fault, the batch's other targets on that arm are answered unprobed (refused)."""
        batch = self.batch
        left = [i for i in batch.order[batch.next:] if int(batch.assigned[i]) == k]
        if not left:
            return
        batch.order = batch.order[:batch.next] + [i for i in batch.order[batch.next:] if i not in left]
        self.count(REFUSED, len(left))
        self.get_logger().error(f"refusing {len(left)} more target(s) of this batch on {self.namespaces[k]}: "
                                "the device faulted")


def main(args=None) -> int:
    torch.set_num_threads(1)             # small tensors at the control rate: threads only contend
    return run_node(CrtkArmDriver, args)


if __name__ == "__main__":
    raise SystemExit(main())
