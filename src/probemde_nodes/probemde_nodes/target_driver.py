"""What every arm driver of the graph does with probe targets, whatever arm probes them (the simulated arms of
nodes/arm_driver.py, a CRTK robot of nodes/crtk_arm_driver.py): it pairs each batch of /probemde/probe_targets with
the prediction it was planned from, checks that tissue map (arm/tissue_map.py; an invalid or missing one refuses
the batch), probes the batch step by step from a timer (a newer batch or /probemde/stop cancels it between steps),
and answers with every contact so far on /probemde/measurements, stamped like the targets, with its status.

A subclass says what it still waits for (``missing``), starts a batch (``start_batch``) and reports a finished probe
(``probed``); a batch is any object with ``step()``, ``unprobed``, ``results`` and ``contacts()`` (arm/batch.py).
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import String

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.body import seen_tissue, std_of_m
from probemde_core.arm.tissue_map import StampedMap, TissueMapLimits, TissueMaps, map_camera
from probemde_core.errors import ProbeMDEError
from probemde_core.wire.contract import PHASE_IDLE, PHASE_PROBING, PHASE_WAITING, PROBE_PLANNER, TOPICS, ArmStatus, \
    ServerStatus

from .conversions import calibration_from_info, camera_from_info, cloud_to_numpy, header, image_to_numpy, \
    numpy_to_cloud, stamp_ns, status_message, status_records
from .node_util import ERROR, OK, STATUS_READER_QOS, WARN, Diagnostics, Throttled, camera_reader_qos, declare, \
    declare_arm_configs, declare_sanity_limits, topic_qos

#: outcomes of targets that were never probed: refused (no valid map, or too many), cancelled (stop, newer batch)
REFUSED, CANCELLED = "refused", "cancelled"
#: what a batch's ``step()`` returns while its probe is still under way (a device's probe spans many steps)
BUSY = "busy"
#: predictions held in each map part's reader queue: a part of the prediction the targets were planned from must
#: not be dropped while the process is busy (the MDE server and the planner may share it)
MAP_QUEUE_DEPTH = 32
#: how long targets wait for the planner status naming their prediction when none came since the last batch, and
#: for the MDE server's status with their map's sanity figure once the server has published figures
STATUS_GRACE_S = 0.5
#: seconds between the steps of a batch by default (the simulated arms: one probe each): the executor serves
#: everything else in between
STEP_PERIOD_S = 0.001


def map_qos(topic: str) -> QoSProfile:
    """The contract's QoS of a map part's topic, with a reader queue deep enough that no part is lost."""
    qos = topic_qos(topic)
    return QoSProfile(history=qos.history, depth=MAP_QUEUE_DEPTH, reliability=qos.reliability,
                      durability=qos.durability)


class TargetDriver(Node):
    """The targets-to-measurements contract of an arm driver; a batch is stepped every STEP_PERIOD_S unless the
    subclass sets another period."""

    def __init__(self, name: str, arms_purpose: str) -> None:
        super().__init__(name)
        self.error = Throttled(self.get_logger().error)     # refusals: one line per cause per 5 s
        self.warn = Throttled(self.get_logger().warning)
        self.cfgs = load_arm_configs(declare_arm_configs(self, arms_purpose))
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
        self.camera = None
        self.points = np.zeros((0, 5))         # x, y, z, u, v of every contact so far
        self.statuses: Counter = Counter()
        self.simulated_s = 0.0                 # seconds the arms spent probing (simulated, or a device's real ones)
        self.compute_s = 0.0
        self.pending = None                    # targets that came before what they wait for (missing, their map)
        self.pending_since = 0.0               # when they came (time.monotonic)
        self.answered_ns = 0                   # stamp of the last targets answered
        self.maps = TissueMaps()               # the last predictions by stamp; the planner's planned-from stamps
        self.batch = None                      # the batch being probed, stepped by the timer
        self.batch_msg = None                  # its targets message
        self.batch_pixels = np.zeros((0, 2))   # its targets' pixels (those inside the image)
        self.refusal = None                    # why the last batch was refused, if it was
        self.fault = None                      # why the last batch failed in the arm, if it did
        self.last_batch: Counter = Counter()   # outcomes of the last batch
        self.meas_pub = self.create_publisher(PointCloud2, TOPICS["measurements"], topic_qos(TOPICS["measurements"]))
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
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
        self.step_timer = self.create_timer(STEP_PERIOD_S, self.step)
        self.step_timer.cancel()               # runs while a batch is probed
        self.create_timer(0.1, self.expire_pending)
        self.diagnostics = Diagnostics(self, self.health)

    def set_step_period(self, period_s: float) -> None:
        """Step batches every ``period_s`` (e.g. a device's control period)."""
        self.destroy_timer(self.step_timer)
        self.step_timer = self.create_timer(period_s, self.step)
        self.step_timer.cancel()

    # ------------------------------------------------------------------ what a subclass says
    def missing(self) -> list[str]:
        """What targets still wait for besides the camera info and their map (e.g. the scene description)."""
        return []

    def start_batch(self, pixels: np.ndarray, tissue, tissue_map: StampedMap):
        """A batch probing ``pixels`` (n, 2) of the camera; ``tissue``: the checked map's tissue (arm/body.py)."""
        raise NotImplementedError

    def probed(self, index: int, arm_index: int, result) -> None:
        """One probe of the current batch ended (``result`` as its batch gives it)."""

    # ------------------------------------------------------------------ health and status
    def health(self) -> tuple[bytes, str]:
        if self.refusal is not None:
            return ERROR, f"refused {self.last_batch[REFUSED]} target(s): {self.refusal}"
        if self.fault is not None:
            return ERROR, f"arm fault: {self.fault}"
        if self.pending is not None:
            missing = self.missing() + ([] if self.camera is not None else ["camera info"])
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

    def count(self, outcome: str, n: int = 1) -> None:
        self.statuses[outcome] += n
        self.last_batch[outcome] += n

    # ------------------------------------------------------------------ inputs
    def reset_contacts(self) -> None:
        """Forget every contact (a new scene): the answer is an empty set, stamp 0, which answers no targets."""
        self.cancel("a new scene description came")
        self.points = np.zeros((0, 5))
        self.statuses.clear()
        self.publish_measurements(header(Time()))

    def expire_pending(self) -> None:
        """Targets that wait for the prediction they were planned from wait at most map_max_age_s (for the first
        map, as long as it takes); those that wait for their planner status, at most STATUS_GRACE_S."""
        if self.pending is None or self.missing() or self.camera is None:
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

    # ------------------------------------------------------------------ a batch
    def answer_pending(self) -> None:
        """Probe the waiting targets once what they wait for and their map are in; refuse them on a bad map."""
        if self.pending is None or self.batch is not None:
            return
        msg = self.pending
        tissue_map, plan = self.maps.select(stamp_ns(msg.header.stamp))
        in_grace = time.monotonic() - self.pending_since < STATUS_GRACE_S
        status_due = in_grace and (self.maps.plan_may_come(self.answered_ns) or
                                   (tissue_map is not None and self.maps.sanity_may_come(tissue_map)))
        if self.missing() or self.camera is None or tissue_map is None or status_due:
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
        self.fault, self.refusal, self.last_batch = None, None, Counter()
        self.publish_status(PHASE_PROBING)
        self.batch, self.batch_msg = self.start_batch(uv[ok], tissue, tissue_map), msg
        self.batch_pixels = uv[ok]
        self.step_timer.reset()

    def step(self) -> None:
        """One step of the current batch; the answer once it is done."""
        if self.batch is None:
            self.step_timer.cancel()
            return
        out = self.batch.step()
        if out is None:
            self.finish()
        elif out is not BUSY:
            self.probed(*out)

    def cancel(self, why: str) -> None:
        """Stop the current batch before its next probe and answer it."""
        if self.batch is None:
            return
        left = self.batch.unprobed
        if left:
            self.count(CANCELLED, left)
            self.get_logger().warning(f"batch cancelled with {left} of {len(self.batch.results)} targets unprobed: "
                                      f"{why}")
        self.finish()

    def finish(self) -> None:
        """Answer the current batch with its contacts so far."""
        batch, msg = self.batch, self.batch_msg
        self.batch, self.batch_msg = None, None
        self.step_timer.cancel()
        self.points = np.vstack([self.points, batch.contacts()])
        self.finished()
        self.publish_status(PHASE_IDLE)            # first: the planner reads the probing seconds before it replans
        self.publish_measurements(header(msg.header.stamp))   # stamped like the targets it answers
        self.answered_ns = stamp_ns(msg.header.stamp)
        self.diagnostics.update()
        self.answer_pending()

    def finished(self) -> None:
        """The current batch is over, before it is answered (a subclass may publish what it gathered)."""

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

    def publish_measurements(self, hdr) -> None:
        p = self.points
        self.meas_pub.publish(numpy_to_cloud({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "u": p[:, 3], "v": p[:, 4]},
                                             hdr))

    def waiting(self) -> None:
        """Publish the first status (a subclass calls it once its own state is built)."""
        self.publish_status(PHASE_WAITING)
