"""Simulated CRTK device: the simulated Virtuoso arms behind CRTK topics, one namespace per arm (default /ves/right,
/ves/left), so the CRTK arm driver can be run and tested without hardware (`probemde session --arm crtk`).

Per arm it takes ``move_cp`` (a joint-space move at the joint speeds to a pose from which the tip can go on along the
goal orientation's z axis), ``servo_cp`` (followed at once) and ``hold``
(PoseStamped tip positions in the arm's base frame, arm_base / left_arm_base), and publishes ``measured_cp`` (the
nominal model of noisy encoder readings), ``measured_js`` (the four actuators), the capacitance at the real tip on
``<ns>/capacitance`` [pF] and ``operating_state`` (ENABLED, or FAULT). The world is the scene on
/sim/scene_description; the arms' model errors and noise are drawn as the simulated arm driver's are.

``real_time_factor`` simulates a device that many times faster (tests, quick sessions). Fault injection, for tests
of a driver: ``fault_silent_after_s`` stops every publication once the device has been
driven that long, ``fault_state_after_s`` reports FAULT from then on, ``overshoot_m`` pushes each servo step that much
further than asked.
"""
from __future__ import annotations

import numpy as np
import torch
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Float64, String

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.probe import SimulatedArm
from probemde_core.arm.servo_arm import ServoArm, quaternion_heading
from probemde_core.arm.urdf import base_link
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.scene import scene_from_json
from probemde_core.streams import run_generator
from probemde_core.wire.contract import SIM_CRTK_ARM, TOPICS
from probemde_core.wire.crtk import ACTUATOR_NAMES, CAPACITANCE_SUFFIX, ENABLED, FAULT, crtk_topic

from ..conversions import pose_orientation, pose_stamped, pose_to_numpy
from ..node_util import OK, WARN, Diagnostics, declare, declare_arm_configs, declare_crtk_namespaces, run_node, \
    topic_qos

#: CRTK topics: reliable, only the latest matters (a best-effort reader matches too)
CRTK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
#: how often the operating state is published [Hz] (measured_cp, measured_js and the signal: every tick)
STATE_RATE_HZ = 10.0


class SimCrtkArm(Node):
    def __init__(self) -> None:
        super().__init__(SIM_CRTK_ARM)
        configs = declare_arm_configs(self, "the arms this device simulates (default: the right and the left arm)")
        self.cfgs = load_arm_configs(configs)
        self.namespaces = declare_crtk_namespaces(self, self.cfgs)
        seed = declare(self, "seed", 0, "seed of the simulated sensor/encoder noise and model errors", (0, 2**31 - 1))
        scene_seed = declare(self, "scene_seed", -1, "the scene's seed, if known: the arms then draw their model "
                             "errors as the simulated arm driver's (-1: from seed alone)", (-1, 2**31 - 1))
        stream = declare(self, "stream", "", "with scene_seed: the benchmark row whose draws to repeat")
        rate = declare(self, "rate_hz", 200.0, "control and publication rate [Hz]", (1.0, 2000.0))
        self.periods = declare(self, "real_time_factor", 1, "control periods simulated per tick: a device this many "
                               "times faster than the arm config's speeds (moves, sensor time; a driver then needs "
                               "its max_speed_m_s raised as much)", (1, 100))
        self.silent_after_s = declare(self, "fault_silent_after_s", -1.0, "fault injection: stop publishing after "
                                      "being driven this long [s] (-1: never)", (-1.0, 1e6))
        self.fault_after_s = declare(self, "fault_state_after_s", -1.0, "fault injection: report FAULT after "
                                     "being driven this long [s] (-1: never)", (-1.0, 1e6))
        self.overshoot_m = declare(self, "overshoot_m", 0.0, "fault injection: each servo step goes this much "
                                   "further than asked [m]", (0.0, 0.1))
        self.rng = run_generator(seed, scene_seed, stream) if scene_seed >= 0 else np.random.default_rng(seed)
        self.arms = [SimulatedArm(c, self.rng) for c in self.cfgs]   # model errors drawn as the arm driver's
        self.devices: list[ServoArm] | None = None
        self.driven_s = 0.0                     # how long the device has been commanded (for the fault injection)
        self.commanded = False
        self.pubs = []
        for k, ns in enumerate(self.namespaces):
            t = lambda s, ns=ns: crtk_topic(ns, s)  # noqa: E731
            self.pubs.append({"cp": self.create_publisher(PoseStamped, t("measured_cp"), CRTK_QOS),
                              "setpoint": self.create_publisher(PoseStamped, t("setpoint_cp"), CRTK_QOS),
                              "js": self.create_publisher(JointState, t("measured_js"), CRTK_QOS),
                              "cap": self.create_publisher(Float64, t(CAPACITANCE_SUFFIX), CRTK_QOS),
                              "state": self.create_publisher(String, t("operating_state"), CRTK_QOS)})
            self.create_subscription(PoseStamped, t("move_cp"), lambda m, k=k: self.on_pose(k, m, "move"), CRTK_QOS)
            self.create_subscription(PoseStamped, t("servo_cp"), lambda m, k=k: self.on_pose(k, m, "servo"),
                                     CRTK_QOS)
            self.create_subscription(Empty, t("hold"), lambda m, k=k: self.on_hold(k), CRTK_QOS)
        self.create_subscription(String, TOPICS["scene"], self.on_scene, topic_qos(TOPICS["scene"]))
        self.dt_s = 1.0 / rate
        self.ticks = 0
        self.slow_every = max(1, int(round(rate / STATE_RATE_HZ)))
        self.create_timer(self.dt_s, self.tick)
        self.diagnostics = Diagnostics(self, self.health)
        arms = ", ".join(f"{c.name} on {ns}" for c, ns in zip(self.cfgs, self.namespaces))
        self.get_logger().info(f"simulated CRTK arms: {arms}")

    def health(self) -> tuple[bytes, str]:
        if self.devices is None:
            return WARN, "waiting for a scene description"
        return OK, f"{len(self.devices)} arm(s) enabled"

    def on_scene(self, msg: String) -> None:
        try:
            scene = scene_from_json(msg.data)
        except ProbeMDEError as exc:
            self.get_logger().warning(f"ignoring scene description: {exc}")
            return
        self.devices = [ServoArm(arm, scene, self.rng, self.overshoot_m) for arm in self.arms]
        self.get_logger().info(f"scene seed {scene.seed} loaded")

    @property
    def silent(self) -> bool:
        return 0 <= self.silent_after_s <= self.driven_s

    @property
    def faulted(self) -> bool:
        return 0 <= self.fault_after_s <= self.driven_s

    def on_pose(self, k: int, msg: PoseStamped, kind: str) -> None:
        if self.devices is None or self.faulted:
            return
        try:
            target = pose_to_numpy(msg)
            heading = quaternion_heading(pose_orientation(msg)) if kind == "move" else None
        except ValueError as exc:
            self.get_logger().warning(f"ignoring {kind}_cp: {exc}")
            return
        self.commanded = True
        device = self.devices[k]
        ok = device.move(target, heading) if kind == "move" else device.servo(target)
        if not ok:
            self.get_logger().warning(f"{self.namespaces[k]}: no pose puts the tip at {np.round(target * 1e3, 2)} mm "
                                      f"({kind}_cp ignored)")
        self.pubs[k]["setpoint"].publish(pose_stamped(target, base_link(device.cfg), self.get_clock().now().to_msg()))
        if kind == "servo":
            self.publish(k)                     # a servo step is answered at once

    def on_hold(self, k: int) -> None:
        if self.devices is not None:
            self.devices[k].hold()

    def tick(self) -> None:
        if self.devices is None:
            return
        if self.commanded:
            self.driven_s += self.dt_s * self.periods
        self.ticks += 1
        slow = self.ticks % self.slow_every == 0
        for k, device in enumerate(self.devices):
            device.tick(self.periods)
            self.publish(k, slow)

    def publish(self, k: int, slow: bool = False) -> None:
        """measured_js, the capacitance and measured_cp; with ``slow``, the operating state too."""
        if self.silent:
            return
        device, pubs = self.devices[k], self.pubs[k]
        stamp = self.get_clock().now().to_msg()
        pubs["js"].publish(JointState(header=pose_stamped(np.zeros(3), base_link(device.cfg), stamp).header,
                                      name=[device.cfg.link_prefix + n for n in ACTUATOR_NAMES],
                                      position=device.measured_actuators().tolist()))
        pubs["cap"].publish(Float64(data=device.capacitance_pf()))
        pubs["cp"].publish(pose_stamped(device.measured_tip_m(), base_link(device.cfg), stamp))   # last: it completes
        if slow or self.faulted:
            pubs["state"].publish(String(data=FAULT if self.faulted else ENABLED))


def main(args=None) -> int:
    torch.set_num_threads(1)             # small tensors at the control rate: threads only contend
    return run_node(SimCrtkArm, args)


if __name__ == "__main__":
    raise SystemExit(main())
