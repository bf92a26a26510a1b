"""Concentric-tube arm driver (simulated Virtuoso arms, right and left by default): sends each target ray to an
arm that reaches it, probes it until capacitance contact, and publishes joint states (per arm: the URDF's
joint names and values, in its base frame), the capacitance signal, markers, all measurements so far, the
URDF of the endoscope with its arms on /robot_description, and its health on /diagnostics (WARN on safety
stops or targets waiting for a scene, camera info or depth, ERROR when a probe fails in the arm model). The tube
bodies are checked against the tissue of the latest /probemde/depth (the prediction the planner plans from;
arm/body.py): targets wait until one has arrived, so no probe ever runs without that check.

A lab's own arm driver replaces this node by answering /probemde/probe_targets with a
/probemde/measurements cloud (x, y, z in camera_optical, u, v) stamped like the targets it answers.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import torch
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import ColorRGBA, Float64, String
from visualization_msgs.msg import Marker, MarkerArray

from probemde_core.arm.body import DepthMapTissue, seen_tissue
from probemde_core.arm.config import load_arm_configs
from probemde_core.arm.kinematics import actuators_to_joints
from probemde_core.arm.ordering import check_order
from probemde_core.arm.probe import SimulatedArm, check_approach, check_transit
from probemde_core.arm.touch import probe_batch
from probemde_core.arm.urdf import base_link, joint_names, system_urdf
from probemde_core.contract import ARM_DRIVER, PHASE_IDLE, PHASE_PROBING, PHASE_WAITING, TOPICS, ArmStatus
from probemde_core.errors import ProbeMDEError
from probemde_core.scene import AirwayScene
from probemde_core.streams import run_generator

from ..conversions import FRAME_ID, camera_from_info, cloud_to_numpy, header, image_to_numpy, numpy_to_cloud, \
    status_message
from ..node_util import ERROR, OK, WARN, Diagnostics, camera_reader_qos, declare, declare_arm_configs, run_node, \
    topic_qos


class ArmDriver(Node):
    def __init__(self) -> None:
        super().__init__(ARM_DRIVER)
        configs = declare_arm_configs(self, "the arms this driver simulates (default: the right and the left arm)")
        seed = declare(self, "seed", 0, "seed of the simulated sensor/encoder noise and model errors", (0, 2**31 - 1))
        scene_seed = declare(self, "scene_seed", -1, "the simulated scene's seed, if known: the arms then draw from "
                             "the benchmark's generator for (seed, scene, stream) (-1: a generator from seed alone)",
                             (-1, 2**31 - 1))
        stream = declare(self, "stream", "", "with scene_seed: the benchmark row whose draws to repeat (its strategy)")
        self.trace_samples = declare(self, "trace_samples", 20, "joint-state/capacitance samples published per probe",
                                     (1, 10000))
        self.rng = run_generator(seed, scene_seed, stream) if scene_seed >= 0 else np.random.default_rng(seed)
        self.order = declare(self, "probe_order", "travel", "how a batch of targets is probed: 'travel' (each arm's "
                             "targets in least-rotation order, as the benchmark) or 'given' (the planner's order)")
        check_order(self.order)                # "probe order must be one of travel, given": the parameter probe_order
        self.approach = declare(self, "probe_approach", "standoff", "where each probe's slow trace starts: "
                                "'standoff' (probing.standoff_m in front of the latest predicted depth, as the "
                                "benchmark) or 'ray' (the ray's first reachable point)")
        check_approach(self.approach)          # "approach must be one of standoff, ray": the parameter probe_approach
        self.transit = declare(self, "probe_transit", "direct", "how the tubes get from one probe to the next: "
                               "'direct' (a partial retraction and one joint-space line where that keeps clear of the "
                               "latest predicted depth, as the benchmark) or 'channel' (retracted in between)")
        check_transit(self.transit)            # "transit must be one of channel, direct": the parameter probe_transit
        self.cfgs = load_arm_configs(configs)
        self.arms = tuple(SimulatedArm(c, self.rng) for c in self.cfgs)   # own model errors and tube state each
        self.scene = None
        self.camera = None
        self.points = np.zeros((0, 5))         # x, y, z, u, v of every contact so far
        self.statuses: Counter = Counter()
        self.simulated_s = 0.0
        self.compute_s = 0.0
        self.pending = None                    # targets that came before the scene, camera info or depth
        self.depth = None                      # latest predicted depth (m), the tissue the body is checked against
        self.joint_pub = self.create_publisher(JointState, TOPICS["joint_states"], topic_qos(TOPICS["joint_states"]))
        self.cap_pub = self.create_publisher(Float64, TOPICS["capacitance"], topic_qos(TOPICS["capacitance"]))
        self.meas_pub = self.create_publisher(PointCloud2, TOPICS["measurements"], topic_qos(TOPICS["measurements"]))
        self.marker_pub = self.create_publisher(MarkerArray, TOPICS["markers"], topic_qos(TOPICS["markers"]))
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
        self.create_subscription(String, TOPICS["scene"], self.on_scene, topic_qos(TOPICS["scene"]))
        self.create_subscription(CameraInfo, TOPICS["camera_info"], self.on_camera_info,
                                 camera_reader_qos(TOPICS["camera_info"]))
        # the depth first: when a depth and targets wait together, the executor takes them in this order, so the
        # tubes are checked against the prediction the targets were planned from
        self.create_subscription(Image, TOPICS["depth"], self.on_depth, topic_qos(TOPICS["depth"]))
        self.create_subscription(PointCloud2, TOPICS["targets"], self.on_targets, topic_qos(TOPICS["targets"]))
        self.description_pub = self.create_publisher(String, TOPICS["robot_description"],
                                                     topic_qos(TOPICS["robot_description"]))
        self.description_pub.publish(String(data=system_urdf(list(self.cfgs))))
        self.fault = None                      # why the last batch failed in the arm model, if it did
        self.last_batch: Counter = Counter()   # outcomes of the last batch
        self.diagnostics = Diagnostics(self, self.health)
        self.get_logger().info(f"arms: {', '.join(f'{c.name} ({c.source})' for c in self.cfgs)}")
        self.publish_status(PHASE_WAITING)

    def health(self) -> tuple[bytes, str]:
        if self.fault is not None:
            return ERROR, f"arm fault: {self.fault}"
        if self.pending is not None:
            missing = [what for what, have in (("scene description", self.scene), ("camera info", self.camera),
                                               (f"predicted depth ({TOPICS['depth']})", self.depth)) if have is None]
            return WARN, f"targets wait for {' and '.join(missing)}"
        stops = self.last_batch.get("safety_stop", 0)
        if stops:
            return WARN, f"safety stop on {stops} of {sum(self.last_batch.values())} probes of the last batch"
        return OK, f"{sum(self.statuses.values())} probes, {len(self.points)} contacts"

    def publish_status(self, phase: str) -> None:
        status = ArmStatus(phase=phase, probes=sum(self.statuses.values()), contacts=len(self.points),
                           simulated_s=self.simulated_s, compute_s=self.compute_s, outcomes=self.statuses)
        self.status_pub.publish(status_message(self.get_clock().now().to_msg(), status))

    def on_scene(self, msg: String) -> None:
        try:
            self.scene = AirwayScene.from_json(msg.data)
        except ProbeMDEError as exc:
            self.get_logger().warning(f"ignoring scene description: {exc}")
            return
        self.points = np.zeros((0, 5))
        self.statuses.clear()
        self.publish_measurements(header(Time()))          # an empty set; stamp 0 answers no targets
        self.get_logger().info(f"scene seed {self.scene.params['seed']} loaded")
        self.answer_pending()

    def answer_pending(self) -> None:
        if self.pending is not None and self.ready():
            msg, self.pending = self.pending, None
            self.on_targets(msg)

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            self.camera = camera_from_info(msg)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring camera info: {exc}")
            return
        self.answer_pending()

    def on_depth(self, msg: Image) -> None:
        try:
            depth = image_to_numpy(msg, "32FC1").astype(np.float64)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring depth: {exc}", throttle_duration_sec=5.0)
            return
        self.depth = depth
        self.answer_pending()

    def ready(self) -> bool:
        """Whether targets can be probed: the scene, its camera and a predicted depth to check the tubes against."""
        return self.scene is not None and self.camera is not None and self.depth is not None

    def tissue(self) -> DepthMapTissue:
        """The latest predicted depth as the tissue the tube bodies are checked against (once ready())."""
        h, w = self.depth.shape
        return seen_tissue(self.camera.scaled(w, h), self.depth, self.cfgs)

    def on_targets(self, msg: PointCloud2) -> None:
        if not self.ready():
            self.pending = msg                 # answered once the scene, camera info and a depth are in
            self.diagnostics.update()
            return
        try:
            cols = cloud_to_numpy(msg, ("x", "y", "z"))
        except ValueError as exc:
            self.get_logger().warning(f"ignoring targets: {exc}")
            return
        rays = np.stack([cols["x"], cols["y"], cols["z"]], 1).astype(np.float64)
        uv, _ = self.camera.project(rays)
        ok = np.isfinite(rays).all(1) & (rays[:, 2] > 0) & self.camera.contains(np.nan_to_num(uv, nan=-1.0))
        if not ok.all():
            self.get_logger().warning(f"rejecting {int((~ok).sum())} target(s) outside the image")
        self.publish_status(PHASE_PROBING)
        markers = MarkerArray()
        pixels = uv[ok]
        self.fault, self.last_batch = None, Counter()

        def probed(i: int, k: int, result) -> None:
            self.statuses[result.status] += 1
            self.last_batch[result.status] += 1
            self.simulated_s += result.duration_s
            self.compute_s += result.compute_s
            self.publish_trace(result, self.cfgs[k])
            markers.markers.append(self.path_marker(result, len(markers.markers)))

        def refused(i: int, exc: ProbeMDEError) -> None:    # the arm model refused: report it, answer the rest
            self.fault = str(exc)
            self.get_logger().error(f"probe of pixel {pixels[i].round(1).tolist()} failed: {exc}")

        # each target on an arm that reaches its ray, in travel order (or the planner's), as the benchmark's sensor
        results = probe_batch(self.arms, self.scene, self.camera, pixels, self.rng, self.tissue(), self.order,
                              self.approach, self.transit, on_result=probed, on_error=refused)
        # the batch's contacts in the order of its targets, as the benchmark's ArmTouch returns them
        contacts = [[*r.sensed_point_m, *r.measured_uv] for r in results
                    if r is not None and r.status == "contact" and r.measured_uv is not None]
        self.points = np.vstack([self.points, np.reshape(contacts, (-1, 5))])
        self.marker_pub.publish(markers)
        self.publish_status(PHASE_IDLE)            # first: the planner reads the probing seconds before it replans
        self.publish_measurements(header(msg.header.stamp))   # stamped like the targets it answers
        self.diagnostics.update()

    def publish_trace(self, result, cfg) -> None:
        """Joint states (the URDF's joints of the arm, nominal model, in its base frame) and capacitance along one
        probe."""
        n = len(result.time_s)
        if not n:
            return
        names = joint_names(cfg)
        samples = np.unique(np.linspace(0, n - 1, min(n, self.trace_samples)).astype(int))
        joints = actuators_to_joints(torch.as_tensor(result.actuators[samples], dtype=torch.float64), cfg).numpy()
        for i, q in zip(samples, joints):
            stamp = self.get_clock().now().to_msg()
            self.joint_pub.publish(JointState(header=header(stamp, base_link(cfg)), name=names,
                                              position=q.tolist()))
            self.cap_pub.publish(Float64(data=float(result.signal_pf[i])))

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
