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
batch: it is answered with no new contacts and every target counted as 'refused' in the status. So is a batch of more than
max_targets_per_batch targets. A batch is probed one probe per timer step, so parameter services, a newer batch and
/probemde/stop are served between probes: the last two cancel it there, and it is answered with what was probed.

A lab's own arm driver replaces this node by answering /probemde/probe_targets with a
/probemde/measurements cloud (x, y, z in camera_optical, u, v) stamped like the targets it answers.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np
import torch
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import ColorRGBA, Float64, String
from visualization_msgs.msg import Marker, MarkerArray

from probemde_core.arm.batch import SteppedBatch
from probemde_core.arm.body import seen_tissue, std_of_m
from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.kinematics import actuators_to_joints
from probemde_core.arm.policy import DEFAULT_POLICY, ProbePolicy
from probemde_core.arm.probe import ProbeResult, SimulatedArm
from probemde_core.arm.tissue_map import TissueMapLimits, TissueMaps, map_camera
from probemde_core.arm.touch import iter_probe_batch
from probemde_core.arm.urdf import ROOT_LINK, joint_names, system_urdf
from probemde_core.wire.bag.tf import TransformStream
from probemde_core.wire.contract import ARM_DRIVER, PHASE_IDLE, PHASE_PROBING, PHASE_WAITING, PROBE_PLANNER, TOPICS, \
    ArmStatus, ServerStatus
from probemde_core.errors import ProbeMDEError
from probemde_core.sim.scene import scene_from_json
from probemde_core.streams import run_generator

from ..conversions import FRAME_ID, calibration_from_info, camera_from_info, cloud_to_numpy, header, image_to_numpy, \
    numpy_to_cloud, stamp_ns, status_message, status_records
from ..node_util import ERROR, OK, STATUS_READER_QOS, WARN, Diagnostics, Throttled, camera_reader_qos, declare, \
    declare_arm_configs, declare_sanity_limits, run_node, topic_qos
from ..transforms import dds_tf_publisher

#: outcomes of targets that were never probed: refused (no valid map, or too many), cancelled (stop, newer batch)
REFUSED, CANCELLED = "refused", "cancelled"
#: seconds between the steps of a batch (one probe each): the executor serves everything else in between
STEP_PERIOD_S = 0.001
#: predictions held in each map part's reader queue: a part of the prediction the targets were planned from must
#: not be dropped while the process is busy (the MDE server and the planner may share it)
MAP_QUEUE_DEPTH = 32
#: how long targets wait for the planner status naming their prediction when none came since the last batch, and
#: for the MDE server's status with their map's sanity figure once the server has published figures
STATUS_GRACE_S = 0.5



def map_qos(topic: str) -> QoSProfile:
    """The contract's QoS of a map part's topic, with a reader queue deep enough that no part is lost."""
    qos = topic_qos(topic)
    return QoSProfile(history=qos.history, depth=MAP_QUEUE_DEPTH, reliability=qos.reliability,
                      durability=qos.durability)


class ArmDriver(Node):
    def __init__(self) -> None:
        super().__init__(ARM_DRIVER)
        self.error = Throttled(self.get_logger().error)     # refusals: one line per cause per 5 s
        self.warn = Throttled(self.get_logger().warning)
        configs = declare_arm_configs(self, "the arms this driver simulates (default: the right and the left arm)")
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
        self.max_targets = declare(self, "max_targets_per_batch", 64, "a batch of more targets is refused whole "
                                   "(the planner sends per_iteration or exhaustive_batch at a time)", (1, 100000))
        d = TissueMapLimits()
        self.limits = TissueMapLimits(
            min_valid_share=declare(self, "map_min_valid_share", d.min_valid_share, "share of a tissue map's pixels "
                                    "that must hold a finite, positive depth", (0.01, 1.0)),
            min_depth_m=declare(self, "map_min_depth_m", d.min_depth_m, "nearest plausible depth of a tissue map [m]",
                                (1e-6, 1.0)),
            max_depth_m=declare(self, "map_max_depth_m", d.max_depth_m, "farthest plausible depth of a tissue map "
                                "[m]", (1e-3, 100.0)),
            max_age_s=declare(self, "map_max_age_s", d.max_age_s, "how far a tissue map's stamp may lie from its "
                              "targets' [s]; also how long targets wait for the prediction they were planned from",
                              (0.1, 3600.0)),
            **declare_sanity_limits(self, "map_", "a map", "(in its MDE server's status) is refused"))
        self.cfgs = load_arm_configs(configs)
        self.arms = tuple(SimulatedArm(c, self.rng) for c in self.cfgs)   # own model errors and tube state each
        self.scene = None
        self.camera = None
        self.points = np.zeros((0, 5))         # x, y, z, u, v of every contact so far
        self.statuses: Counter = Counter()
        self.simulated_s = 0.0
        self.compute_s = 0.0
        self.pending = None                    # targets that came before the scene, camera info or their map
        self.pending_since = 0.0               # when they came (time.monotonic)
        self.answered_ns = 0                   # stamp of the last targets answered
        self.maps = TissueMaps()               # the last predictions by stamp; the planner's planned-from stamps
        self.batch: SteppedBatch | None = None  # the batch being probed, one probe per step
        self.batch_msg = None                  # its targets message
        self.batch_pixels = np.zeros((0, 2))   # its targets' pixels (those inside the image)
        self.markers = MarkerArray()
        self.refusal = None                    # why the last batch was refused, if it was
        self.joint_pub = self.create_publisher(JointState, TOPICS["joint_states"], topic_qos(TOPICS["joint_states"]))
        self.joints = [self.rest_joints(k) for k in range(len(self.arms))]   # each arm's joint values now
        joint_rate_hz = declare(self, "joint_state_rate_hz", 10.0, "how often /arm/joint_states repeats every "
                                "movable joint of all arms at its latest value, as joint_state_broadcaster does "
                                "(0: only along probes)", (0.0, 1000.0))
        if joint_rate_hz > 0:
            self.create_timer(1.0 / joint_rate_hz, self.publish_joint_states)
        self.cap_pub = self.create_publisher(Float64, TOPICS["capacitance"], topic_qos(TOPICS["capacitance"]))
        self.meas_pub = self.create_publisher(PointCloud2, TOPICS["measurements"], topic_qos(TOPICS["measurements"]))
        self.marker_pub = self.create_publisher(MarkerArray, TOPICS["markers"], topic_qos(TOPICS["markers"]))
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
        self.create_subscription(String, TOPICS["scene"], self.on_scene, topic_qos(TOPICS["scene"]))
        self.create_subscription(CameraInfo, TOPICS["camera_info"], self.on_camera_info,
                                 camera_reader_qos(TOPICS["camera_info"]))
        # the statuses (the server's sanity figure of a map, the planner's planned-from stamp) and the map's parts
        # first: when they and targets wait together, the executor takes them in this order, so the targets find
        # the prediction they were planned from and the map its figure
        self.create_subscription(DiagnosticArray, TOPICS["status"], self.on_status, STATUS_READER_QOS)
        self.create_subscription(CameraInfo, TOPICS["depth_info"], self.on_depth_info, map_qos(TOPICS["depth_info"]))
        self.create_subscription(Image, TOPICS["variance"], self.on_variance, map_qos(TOPICS["variance"]))
        self.create_subscription(Image, TOPICS["depth"], self.on_depth, map_qos(TOPICS["depth"]))
        self.create_subscription(PointCloud2, TOPICS["targets"], self.on_targets, topic_qos(TOPICS["targets"]))
        self.create_subscription(String, TOPICS["stop"], self.on_stop, topic_qos(TOPICS["stop"]))
        self.description_pub = self.create_publisher(String, TOPICS["robot_description"],
                                                     topic_qos(TOPICS["robot_description"]))
        self.description_pub.publish(String(data=system_urdf(list(self.cfgs))))
        # /tf_static and /tf on DDS too where tf2_msgs is installed (a full ROS install), as robot_state_publisher
        self.tf_stream, self.publish_tf = TransformStream(), dds_tf_publisher(self)
        if self.publish_tf is not None:
            self.publish_tf(self.tf_stream.description(system_urdf(list(self.cfgs)),
                                                       self.get_clock().now().nanoseconds))
        self.fault = None                      # why the last batch failed in the arm model, if it did
        self.last_batch: Counter = Counter()   # outcomes of the last batch
        self.step_timer = self.create_timer(STEP_PERIOD_S, self.step)
        self.step_timer.cancel()               # runs while a batch is probed
        self.create_timer(0.1, self.expire_pending)
        self.diagnostics = Diagnostics(self, self.health)
        self.get_logger().info(f"arms: {', '.join(f'{c.name} ({c.source})' for c in self.cfgs)}")
        self.publish_status(PHASE_WAITING)

    def health(self) -> tuple[bytes, str]:
        if self.refusal is not None:
            return ERROR, f"refused {self.last_batch[REFUSED]} target(s): {self.refusal}"
        if self.fault is not None:
            return ERROR, f"arm fault: {self.fault}"
        if self.pending is not None:
            missing = [what for what, have in (("scene description", self.scene), ("camera info", self.camera))
                       if have is None]
            missing += [] if missing else [f"predicted depth ({TOPICS['depth']}) and its variance"]
            return WARN, f"targets wait for {' and '.join(missing)}"
        stops = self.last_batch.get("safety_stop", 0)
        if stops:
            return WARN, f"safety stop on {stops} of {sum(self.last_batch.values())} probes of the last batch"
        return OK, f"{self.probes()} probes, {len(self.points)} contacts"

    def probes(self) -> int:
        """Probes run so far (targets refused or cancelled before their probe are not probes)."""
        return sum(n for k, n in self.statuses.items() if k not in (REFUSED, CANCELLED))

    def publish_status(self, phase: str) -> None:
        status = ArmStatus(phase=phase, probes=self.probes(), contacts=len(self.points),
                           simulated_s=self.simulated_s, compute_s=self.compute_s, outcomes=self.statuses)
        self.status_pub.publish(status_message(self.get_clock().now().to_msg(), status))

    def on_scene(self, msg: String) -> None:
        try:
            self.scene = scene_from_json(msg.data)
        except ProbeMDEError as exc:
            self.get_logger().warning(f"ignoring scene description: {exc}")
            return
        self.cancel("a new scene description came")
        self.points = np.zeros((0, 5))
        self.statuses.clear()
        self.publish_measurements(header(Time()))          # an empty set; stamp 0 answers no targets
        self.get_logger().info(f"scene seed {self.scene.seed} loaded")
        self.answer_pending()

    def expire_pending(self) -> None:
        """Targets that wait for the prediction they were planned from wait at most map_max_age_s (for the first
        map, as long as it takes); those that wait for their planner status, at most STATUS_GRACE_S."""
        if self.pending is None or self.scene is None or self.camera is None:
            return
        self.answer_pending()
        if self.pending is None or time.monotonic() - self.pending_since <= self.limits.max_age_s:
            return
        _, plan = self.maps.select(stamp_ns(self.pending.header.stamp))
        if plan is not None:
            msg, self.pending = self.pending, None
            self.refuse(msg, f"the prediction the targets were planned from (stamp {plan} ns) did not come within "
                        f"{self.limits.max_age_s:g} s")

    def on_camera_info(self, msg: CameraInfo) -> None:
        """The camera targets are projected with: the undistorted pinhole camera of /camera/camera_info (its K), onto
        which the MDE server undistorts a distorted camera's images, so targets, maps and contacts share it."""
        try:
            self.camera = calibration_from_info(msg).undistorted
        except ValueError as exc:
            self.get_logger().warning(f"ignoring camera info: {exc}")
            return
        self.answer_pending()

    def on_depth_info(self, msg: CameraInfo) -> None:
        try:
            self.maps.add(stamp_ns(msg.header.stamp), camera=camera_from_info(msg))
        except ValueError as exc:
            self.maps.add(stamp_ns(msg.header.stamp), error=f"its camera info is unreadable: {exc}")

    def on_map_part(self, msg: Image, part: str) -> None:
        """A depth or variance image: kept by stamp (an unreadable one makes its map invalid)."""
        try:
            self.maps.add(stamp_ns(msg.header.stamp), **{part: image_to_numpy(msg, "32FC1").astype(np.float64)})
        except ValueError as exc:
            self.warn(f"unreadable {part}: {exc}")
            self.maps.add(stamp_ns(msg.header.stamp), error=f"its {part} is unreadable: {exc}")
        self.answer_pending()

    def on_depth(self, msg: Image) -> None:
        self.on_map_part(msg, "depth_m")

    def on_variance(self, msg: Image) -> None:
        self.on_map_part(msg, "variance_m2")

    def on_status(self, msg: DiagnosticArray) -> None:
        """The planner's status names the prediction its next targets are planned from; the MDE server's gives each
        prediction's sanity figure."""
        for record in status_records(msg, lambda exc: None):       # the planner and the monitor report bad ones
            if record.node == PROBE_PLANNER and record.phase == PHASE_PROBING and record.prediction_stamp_ns:
                self.maps.planned(stamp_ns(msg.header.stamp), record.prediction_stamp_ns)
            elif isinstance(record, ServerStatus) and record.sanity is not None:
                self.maps.add(record.image_stamp_ns, sanity=record.sanity)
        self.answer_pending()

    def on_stop(self, msg: String) -> None:
        why = f"stopped on {TOPICS['stop']}" + (f" ({msg.data})" if msg.data else "")
        self.get_logger().info(why)
        self.cancel(why)
        if self.pending is not None:
            msg, self.pending = self.pending, None
            self.refuse(msg, why)

    def on_targets(self, msg: PointCloud2) -> None:
        self.cancel("a newer batch came")
        try:
            cols = cloud_to_numpy(msg, ("x", "y", "z"))
        except ValueError as exc:
            self.get_logger().warning(f"ignoring targets: {exc}")
            return
        if len(cols["x"]) > self.max_targets:
            self.refuse(msg, f"{len(cols['x'])} targets in one batch (max_targets_per_batch: {self.max_targets})")
            return
        self.pending, self.pending_since = msg, time.monotonic()
        self.answer_pending()

    def answer_pending(self) -> None:
        """Probe the waiting targets once the scene, camera info and their map are in; refuse them on a bad map."""
        if self.pending is None or self.batch is not None:
            return
        msg = self.pending
        tissue_map, plan = self.maps.select(stamp_ns(msg.header.stamp))
        in_grace = time.monotonic() - self.pending_since < STATUS_GRACE_S
        status_due = in_grace and (self.maps.plan_may_come(self.answered_ns) or
                                   (tissue_map is not None and self.maps.sanity_may_come(tissue_map)))
        if self.scene is None or self.camera is None or tissue_map is None or status_due:
            self.diagnostics.update()
            return
        self.pending = None
        cols = cloud_to_numpy(msg, ("x", "y", "z"))
        rays = np.stack([cols["x"], cols["y"], cols["z"]], 1).astype(np.float64)
        problem = tissue_map.problem(self.camera, stamp_ns(msg.header.stamp), self.limits, plan)
        tissue = None
        if problem is None:
            cam = map_camera(self.camera, tissue_map.depth_m.shape, tissue_map.camera)
            try:
                tissue = seen_tissue(cam, tissue_map.depth_m, self.cfgs, std_m=std_of_m(tissue_map.variance_m2))
            except (ProbeMDEError, ValueError) as exc:
                problem = str(exc)
        if problem is not None:
            self.refuse(msg, f"no valid tissue map: {problem}")
            return
        uv, _ = self.camera.project(rays)
        ok = np.isfinite(rays).all(1) & (rays[:, 2] > 0) & self.camera.contains(np.nan_to_num(uv, nan=-1.0))
        if not ok.all():
            self.get_logger().warning(f"rejecting {int((~ok).sum())} target(s) outside the image")
        self.fault, self.refusal, self.last_batch, self.markers = None, None, Counter(), MarkerArray()
        self.publish_status(PHASE_PROBING)
        # each target on an arm that reaches its ray, in travel order (or the planner's), as the benchmark's sensor
        steps = iter_probe_batch(self.arms, self.scene, self.camera, uv[ok], self.rng, tissue, self.policy)
        self.batch, self.batch_msg = SteppedBatch(steps, int(ok.sum())), msg
        self.batch_pixels = uv[ok]
        self.step_timer.reset()

    def step(self) -> None:
        """One probe of the current batch; the answer once it is done."""
        if self.batch is None:
            self.step_timer.cancel()
            return
        out = self.batch.step()
        if out is None:
            self.finish()
            return
        i, k, result = out
        if isinstance(result, ProbeResult):
            self.probed(result, self.cfgs[k])
        else:                                  # the arm model refused this one: report it, go on with the rest
            self.fault = str(result)
            self.get_logger().error(f"probe of pixel {self.batch_pixels[i].round(1).tolist()} failed: {result}")

    def probed(self, result: ProbeResult, cfg) -> None:
        self.statuses[result.status] += 1
        self.last_batch[result.status] += 1
        self.simulated_s += result.duration_s
        self.compute_s += result.compute_s
        self.publish_trace(result, cfg)
        self.markers.markers.append(self.path_marker(result, len(self.markers.markers)))
        self.publish_status(PHASE_PROBING)         # the totals so far, probe by probe

    def cancel(self, why: str) -> None:
        """Stop the current batch before its next probe (the arms are as after any probe) and answer it."""
        if self.batch is None:
            return
        left = self.batch.unprobed
        if left:
            self.statuses[CANCELLED] += left
            self.last_batch[CANCELLED] += left
            self.get_logger().warning(f"batch cancelled with {left} of {len(self.batch.results)} targets unprobed: "
                                      f"{why}")
        self.finish()

    def finish(self) -> None:
        """Answer the current batch with its contacts so far."""
        batch, msg = self.batch, self.batch_msg
        self.batch, self.batch_msg = None, None
        self.step_timer.cancel()
        self.points = np.vstack([self.points, batch.contacts()])
        self.marker_pub.publish(self.markers)
        self.publish_status(PHASE_IDLE)            # first: the planner reads the probing seconds before it replans
        self.publish_measurements(header(msg.header.stamp))   # stamped like the targets it answers
        self.answered_ns = stamp_ns(msg.header.stamp)
        self.diagnostics.update()
        self.answer_pending()

    def refuse(self, msg: PointCloud2, why: str) -> None:
        """Answer targets without probing any: no new contacts, each counted as refused, the reason logged."""
        n = len(cloud_to_numpy(msg, ("x",))["x"])
        self.statuses[REFUSED] += n
        self.fault, self.refusal, self.last_batch = None, why, Counter({REFUSED: n})
        self.error(f"refusing {n} target(s): {why}")
        self.publish_status(PHASE_IDLE)
        self.publish_measurements(header(msg.header.stamp))
        self.answered_ns = stamp_ns(msg.header.stamp)
        self.diagnostics.update()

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

    def publish_measurements(self, hdr) -> None:
        p = self.points
        self.meas_pub.publish(numpy_to_cloud({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "u": p[:, 3], "v": p[:, 4]},
                                             hdr))


def main(args=None) -> int:
    return run_node(ArmDriver, args)


if __name__ == "__main__":
    raise SystemExit(main())
