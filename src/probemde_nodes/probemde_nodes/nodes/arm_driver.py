"""Concentric-tube arm driver (simulated Virtuoso arms, right and left by default): sends each target ray to an
arm that reaches it, probes it until capacitance contact, and publishes joint states (every movable joint of all
arms in each message, at joint_state_rate_hz and along each probe), the capacitance signal, markers, all
measurements so far, the URDF of the endoscope with its arms on /robot_description, and its health on /diagnostics
(WARN on safety stops or targets waiting for a scene, camera info or depth; ERROR when a probe fails in the arm
model or a batch is refused).

The tube bodies are checked against the tissue of a predicted map (/probemde/depth with its /probemde/variance of
the same stamp, the surface moved nearer by the arm config's safety.body_margin_std of its std; arm/body.py): the
prediction the planner's last status names as the one it planned from, else the latest. A map is used only if it
passes arm/tissue_map.py's checks (size and camera, share of valid pixels, depth range, variance, age, that it is
the planned prediction, and the map-sanity figure the MDE server's status gives for its stamp, where one came:
map_max_touch_residual, map_max_u_ratio); targets wait for the first map, but an invalid or missing one refuses the
batch: it is answered with no new contacts and every target counted as 'refused' in the status. So is a batch of
more than max_targets_per_batch targets. A batch is probed one probe per timer step, so parameter services, a newer
batch and /probemde/stop are served between probes: the last two cancel it there, and it is answered with what was
probed.

What it does with targets, maps and answers is target_driver.TargetDriver's, shared with the CRTK arm driver
(nodes/crtk_arm_driver.py), which drives a real robot instead. A lab's own arm driver may also replace this node by
answering /probemde/probe_targets with a /probemde/measurements cloud (x, y, z in camera_optical, u, v) stamped like
the targets it answers.
"""
from __future__ import annotations


import numpy as np
import torch
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64, String
from visualization_msgs.msg import Marker, MarkerArray

from probemde_core.arm.batch import SteppedBatch
from probemde_core.arm.kinematics import actuators_to_joints
from probemde_core.arm.policy import DEFAULT_POLICY, ProbePolicy
from probemde_core.arm.probe import ProbeResult, SimulatedArm
from probemde_core.arm.tissue_map import StampedMap
from probemde_core.arm.touch import iter_probe_batch
from probemde_core.arm.urdf import ROOT_LINK, joint_names, system_urdf
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.scene import scene_from_json
from probemde_core.streams import run_generator
from probemde_core.wire.bag.tf import TransformStream
from probemde_core.wire.contract import ARM_DRIVER, PHASE_PROBING, TOPICS

from ..conversions import FRAME_ID, header
from ..node_util import declare, run_node, topic_qos
from ..target_driver import TargetDriver
from ..transforms import dds_tf_publisher


class ArmDriver(TargetDriver):
    def __init__(self) -> None:
        super().__init__(ARM_DRIVER, "the arms this driver simulates (default: the right and the left arm)")
        seed = declare(self, "seed", 0, "seed of the simulated sensor/encoder noise and model errors", (0, 2**31 - 1))
        scene_seed = declare(self, "scene_seed", -1, "the simulated scene's seed, if known: the arms then draw from "
                             "the benchmark's generator for (seed, scene, stream) (-1: a generator from seed alone)",
                             (-1, 2**31 - 1))
        stream = declare(self, "stream", "", "with scene_seed: the benchmark row whose draws to repeat (its strategy)")
        self.trace_samples = declare(self, "trace_samples", 20, "joint-state/capacitance samples published per probe",
                                     (1, 10000))
        self.rng = run_generator(seed, scene_seed, stream) if scene_seed >= 0 else np.random.default_rng(seed)
        # the probing policy (arm.policy.ProbePolicy): one parameter per option, its default the policy's
        self.policy = ProbePolicy.from_names({
            "probe_order": declare(self, "probe_order", DEFAULT_POLICY.order, "how a batch of targets is probed: "
                                   "'travel' (each arm's targets in least-rotation order, as the benchmark) or "
                                   "'given' (the planner's order)"),
            "probe_approach": declare(self, "probe_approach", DEFAULT_POLICY.approach, "where each probe's slow "
                                      "trace starts: 'standoff' (probing.standoff_m in front of the latest "
                                      "predicted depth, as the benchmark) or 'ray' (the ray's first reachable point)"),
            "probe_transit": declare(self, "probe_transit", DEFAULT_POLICY.transit, "how the tubes get from one "
                                     "probe to the next: 'direct' (a partial retraction and one joint-space line "
                                     "where that keeps clear of the latest predicted depth, as the benchmark) or "
                                     "'channel' (retracted in between)")}, prefix="probe_")
        self.arms = tuple(SimulatedArm(c, self.rng) for c in self.cfgs)   # own model errors and tube state each
        self.scene = None
        self.markers = MarkerArray()
        self.joint_pub = self.create_publisher(JointState, TOPICS["joint_states"], topic_qos(TOPICS["joint_states"]))
        self.joints = [self.rest_joints(k) for k in range(len(self.arms))]   # each arm's joint values now
        joint_rate_hz = declare(self, "joint_state_rate_hz", 10.0, "how often /arm/joint_states repeats every "
                                "movable joint of all arms at its latest value, as joint_state_broadcaster does "
                                "(0: only along probes)", (0.0, 1000.0))
        if joint_rate_hz > 0:
            self.create_timer(1.0 / joint_rate_hz, self.publish_joint_states)
        self.cap_pub = self.create_publisher(Float64, TOPICS["capacitance"], topic_qos(TOPICS["capacitance"]))
        self.marker_pub = self.create_publisher(MarkerArray, TOPICS["markers"], topic_qos(TOPICS["markers"]))
        self.create_subscription(String, TOPICS["scene"], self.on_scene, topic_qos(TOPICS["scene"]))
        self.description_pub = self.create_publisher(String, TOPICS["robot_description"],
                                                     topic_qos(TOPICS["robot_description"]))
        self.description_pub.publish(String(data=system_urdf(list(self.cfgs))))
        # /tf_static and /tf on DDS too where tf2_msgs is installed (a full ROS install), as robot_state_publisher
        self.tf_stream, self.publish_tf = TransformStream(), dds_tf_publisher(self)
        if self.publish_tf is not None:
            self.publish_tf(self.tf_stream.description(system_urdf(list(self.cfgs)),
                                                       self.get_clock().now().nanoseconds))
        self.get_logger().info(f"arms: {', '.join(f'{c.name} ({c.source})' for c in self.cfgs)}")
        self.waiting()

    def missing(self) -> list[str]:
        return [] if self.scene is not None else ["scene description"]

    def on_scene(self, msg: String) -> None:
        try:
            self.scene = scene_from_json(msg.data)
        except ProbeMDEError as exc:
            self.get_logger().warning(f"ignoring scene description: {exc}")
            return
        self.reset_contacts()
        self.get_logger().info(f"scene seed {self.scene.seed} loaded")
        self.answer_pending()

    def start_batch(self, pixels: np.ndarray, tissue, tissue_map: StampedMap) -> SteppedBatch:
        """Each target on an arm that reaches its ray, in travel order (or the planner's), as the benchmark's sensor;
        one probe per step."""
        self.markers = MarkerArray()
        steps = iter_probe_batch(self.arms, self.scene, self.camera, pixels, self.rng, tissue, self.policy)
        return SteppedBatch(steps, len(pixels))

    def probed(self, index: int, arm_index: int, result) -> None:
        if not isinstance(result, ProbeResult):   # the arm model refused this one: report it, go on with the rest
            self.fault = str(result)
            self.get_logger().error(f"probe of pixel {self.batch_pixels[index].round(1).tolist()} failed: {result}")
            return
        self.count(result.status)
        self.simulated_s += result.duration_s
        self.compute_s += result.compute_s
        self.publish_trace(result, self.cfgs[arm_index])
        self.markers.markers.append(self.path_marker(result, len(self.markers.markers)))
        self.publish_status(PHASE_PROBING)         # the totals so far, probe by probe

    def finished(self) -> None:
        self.marker_pub.publish(self.markers)

    def publish_trace(self, result, cfg) -> None:
        """Joint states (joint_state_message: the probing arm's joints along the probe, nominal model) and
        capacitance along one probe."""
        n = len(result.time_s)
        if not n:
            return
        k = next(i for i, c in enumerate(self.cfgs) if c is cfg)
        samples = np.unique(np.linspace(0, n - 1, min(n, self.trace_samples)).astype(int))
        joints = actuators_to_joints(torch.as_tensor(result.actuators[samples], dtype=torch.float64), cfg).numpy()
        for i, q in zip(samples, joints):
            self.joints[k] = q
            self.publish_joint_states()
            self.cap_pub.publish(Float64(data=float(result.signal_pf[i])))

    def rest_joints(self, k: int) -> np.ndarray:
        """Arm ``k``'s joint values where it rests now (retracted, or parked after a probe; nominal model)."""
        actuators = torch.as_tensor(self.arms[k].pose()[None], dtype=torch.float64)
        return actuators_to_joints(actuators, self.cfgs[k]).numpy()[0]

    def joint_state_message(self, stamp) -> JointState:
        """Every movable joint of every arm (the URDF's names, arm by arm) at its latest value, in the system URDF's
        root frame: each message alone places all links, as joint_state_broadcaster's do for robot_state_publisher."""
        names = [name for cfg in self.cfgs for name in joint_names(cfg)]
        return JointState(header=header(stamp, ROOT_LINK), name=names,
                          position=[float(q) for joints in self.joints for q in joints])

    def publish_joint_states(self) -> None:
        """The arms' latest joint values (the joint_state_rate_hz timer, probing or not, and each trace sample);
        their /tf on DDS where tf2_msgs is installed."""
        now = self.get_clock().now()
        msg = self.joint_state_message(now.to_msg())
        self.joint_pub.publish(msg)
        if self.publish_tf is not None:
            self.publish_tf(self.tf_stream.joint_state(msg.name, msg.position, now.nanoseconds))

    def path_marker(self, result, index: int) -> Marker:
        """The tip's path of one probe as a line strip (green on contact, red otherwise)."""
        m = Marker(header=header(self.get_clock().now().to_msg(), FRAME_ID), ns="probe_paths", id=index,
                   type=Marker.LINE_STRIP, action=Marker.ADD)
        m.scale.x = 0.0004
        m.pose.orientation.w = 1.0
        m.color = ColorRGBA(r=0.1, g=0.9, b=0.2, a=1.0) if result.status == "contact" else \
            ColorRGBA(r=0.9, g=0.2, b=0.1, a=1.0)
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                    for p in result.tip_path_m[:: max(1, len(result.tip_path_m) // 50)]]
        return m



def main(args=None) -> int:
    return run_node(ArmDriver, args)


if __name__ == "__main__":
    raise SystemExit(main())
