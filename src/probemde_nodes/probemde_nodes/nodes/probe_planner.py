"""Probe planner: drives the core ProbingLoop (probemde_core.loop.probing_loop) with the MDE server's predictions.

Targets go out as a PointCloud2 of (u, v) on the depth image grid and unit rays (x, y, z) in
camera_optical; the arm driver answers with a measurements cloud (all contacts so far) stamped like the
targets. Those contacts are recorded in the loop (failed targets may be replaced, ``retries``), and
the next prediction computed from them starts the next iteration, until the budget or epsilon is met, or the
fall of U_total per second of probing drops below ``min_gain`` (seconds from the arm driver's status, which it
publishes before the measurements it answers with).
With ``exhaustive: N`` (> 0) the loop sends a grid of about N reachable pixels instead of planning.
A strategy that predicts itself (lookahead) loads the ensemble of ``weights`` and keeps the camera images.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.wire.contract import (ARM_DRIVER, FOXGLOVE_VIEW, MDE_SERVER, PHASE_DONE, PHASE_PROBING, PHASE_WAITING,
                                    PROBE_PLANNER, REASON_EXHAUSTIVE, SESSION_MONITOR, SESSION_RECORDER, TOPICS,
                                    PlannerStatus)
from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.loop.live import (LiveLoopSettings, PendingPredictions, contacts_on_grid, live_loop,
                                     needs_ensemble, with_inputs)
from probemde_core.wire.messages import status_records
from probemde_core.planning import planner_names
from probemde_core.streams import run_generator

from ..conversions import camera_from_info, cloud_to_numpy, header, image_to_numpy, numpy_to_cloud, stamp_ns, \
    status_message
from ..node_util import OK, STATUS_READER_QOS, WARN, Diagnostics, Throttled, camera_reader_qos, declare, \
    declare_arm_configs, PRECISION_HELP, check_precision, run_node, topic_qos

#: targets unanswered (or unsent, for want of an arm driver) this long: /diagnostics warns
STALE_TARGETS_S = 60.0
#: readers of the targets that are no arm driver
WATCHERS = (SESSION_RECORDER, SESSION_MONITOR, FOXGLOVE_VIEW)


class ProbePlanner(Node):
    def __init__(self) -> None:
        super().__init__(PROBE_PLANNER)
        self.warn = Throttled(self.get_logger().warning)    # per-message warnings: one line per cause per 5 s
        strategy = declare(self, "strategy", "probemde", f"point-selection strategy: {', '.join(planner_names())}")
        if strategy not in planner_names():
            raise ValueError(f"unknown strategy '{strategy}' (expected one of {', '.join(planner_names())})")
        per_iteration = declare(self, "per_iteration", 5, "probe targets chosen per iteration", (1, 1000))
        iterations = declare(self, "iterations", 5, "planning iterations (budget = iterations x per_iteration)",
                             (0, 1000))
        epsilon = declare(self, "epsilon", 0.0, "stop once U_total <= epsilon [m^2] (0 = use the budget only)",
                          (0.0, 1.0))
        min_gain = declare(self, "min_gain", 0.0, "stop once the last iteration's fall of U_total per second of "
                           "probing (the arm driver's status) is below this [m^2/s] (0 = off)", (0.0, 1.0))
        retries = declare(self, "retries", 0, "re-plans per iteration for targets that gave no contact", (0, 100))
        seed = declare(self, "seed", 0, "seed of the planner's random generator", (0, 2**31 - 1))
        scene_seed = declare(self, "scene_seed", -1, "the simulated scene's seed, if known: the generator is then "
                             "the benchmark's for (seed, scene, strategy), so the session draws what its row drew "
                             "(-1: unknown, a generator from seed alone)", (-1, 2**31 - 1))
        self.rng = run_generator(seed, scene_seed, strategy) if scene_seed >= 0 else np.random.default_rng(seed)
        exhaustive = declare(self, "exhaustive", 0, "probe a grid of about N reachable points instead of "
                             "planning (0 = off, the normal loop)", (0, 1_000_000))
        batch = declare(self, "exhaustive_batch", 25, "targets per batch in exhaustive mode", (1, 10000))
        reachable_only = declare(self, "reachable_only", True,
                                 "only choose pixels one of the simulated arms can reach (arm configs below)")
        configs = declare_arm_configs(self, "a pixel is allowed if any of them reaches it")
        arm = load_arm_configs(configs) if reachable_only else None
        self.settings = LiveLoopSettings(strategy, iterations, per_iteration, retries, epsilon, exhaustive, batch, arm,
                                         min_gain)
        self.arm_probing_s: float | None = None  # the arm driver's probing seconds so far (its status), if it sends one
        self.strategy = REASON_EXHAUSTIVE if exhaustive else strategy
        self.loop = None                         # made on the first prediction (its grid shape)
        self.camera = None
        weights = declare(self, "weights", "", "ensemble weights directory of strategies that predict themselves "
                          "(lookahead; '' = the shipped default); the session passes the MDE server's")
        device = declare(self, "device", "cpu", "torch device of that ensemble, e.g. cpu or cuda:0")
        precision = check_precision(declare(self, "precision", "auto", PRECISION_HELP))
        self.ensemble = Ensemble.load(weights or None, device=device, precision=precision) \
            if needs_ensemble(self.settings) else None
        self.pending = PendingPredictions(rgb=self.ensemble is not None)
        self.targets_stamp = 0                   # stamp of the last targets sent; 0 before the first
        self.known_contacts = 0                  # contacts in the last measurements cloud
        self.planner_ms_total = 0.0
        self.target_pub = self.create_publisher(PointCloud2, TOPICS["targets"], topic_qos(TOPICS["targets"]))
        self.unsent = None                       # targets held until an arm driver listens (the topic is volatile)
        self.warned_no_arm = False
        self.create_timer(0.1, self.flush_targets)
        self.sent_s = None                       # monotonic time the last targets were made
        self.diagnostics = Diagnostics(self, self.health)
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
        self.create_subscription(CameraInfo, TOPICS["depth_info"], self.on_info, topic_qos(TOPICS["depth_info"]))
        parts = {"depth": "depth", "variance": "variance", "gradient": "gradient"}
        for key, topic in (parts | ({"rgb": "image"} if self.ensemble is not None else {})).items():
            self.create_subscription(Image, TOPICS[topic], lambda msg, k=key: self.on_image(k, msg),
                                     camera_reader_qos(TOPICS[topic]))
        self.create_subscription(PointCloud2, TOPICS["measurements"], self.on_measurements,
                                 topic_qos(TOPICS["measurements"]))
        self.create_subscription(DiagnosticArray, TOPICS["status"], self.on_status, STATUS_READER_QOS)
        self.publish_status(PHASE_WAITING)

    def publish_status(self, phase: str, **values) -> None:
        loop = self.loop
        budget = loop.budget if loop is not None else self.settings.iterations * self.settings.per_iteration
        record = PlannerStatus(phase=phase, strategy=self.strategy, iteration=loop.iteration if loop else 0,
                               planner_ms_total=self.planner_ms_total, budget=budget, **values)
        self.status_pub.publish(status_message(self.get_clock().now().to_msg(), record))

    def health(self) -> tuple[bytes, str]:
        """WARN while no arm driver takes the targets or the measurements that answer them are overdue."""
        loop = self.loop
        if loop is None:
            return WARN, f"waiting for a prediction on {TOPICS['depth']}"
        if loop.done:
            return OK, f"done: {loop.attempts} probes, {loop.contacts} contacts ({loop.stop_reason})"
        age = 0.0 if self.sent_s is None else time.monotonic() - self.sent_s
        if self.unsent is not None and age > 2.0:
            return WARN, f"no arm driver subscribes to {TOPICS['targets']} ({age:.0f} s)"
        if loop.awaiting_contacts and age > STALE_TARGETS_S:
            return WARN, f"targets sent {age:.0f} s ago are unanswered on {TOPICS['measurements']}"
        return OK, f"iteration {loop.iteration}: {loop.attempts} probes, {loop.contacts} contacts"

    def on_info(self, msg: CameraInfo) -> None:
        try:
            self.camera = camera_from_info(msg)
        except ValueError as exc:
            self.warn(f"ignoring camera info: {exc}")

    def on_image(self, key: str, msg: Image) -> None:
        try:
            array = image_to_numpy(msg, ("rgb8", "bgr8") if key == "rgb" else "32FC1")
        except ValueError as exc:
            self.warn(f"ignoring {key}: {exc}")
            return
        if key == "depth" and not np.isfinite(array).all():
            self.warn("ignoring depth with non-finite values")
            return
        self.pending.add_image(stamp_ns(msg.header.stamp), key, array)
        self.try_plan(stamp_ns(msg.header.stamp))

    def on_status(self, msg: DiagnosticArray) -> None:
        for record in status_records(msg, lambda exc: self.warn(f"ignoring status: {exc}")):
            if record.node == MDE_SERVER:
                self.pending.add_status(record)
                self.try_plan(record.image_stamp_ns)
            elif record.node == ARM_DRIVER:
                self.arm_probing_s = record.simulated_s

    def on_measurements(self, msg: PointCloud2) -> None:
        """Record the contacts that answer our last targets; send replacements or wait for the next prediction."""
        try:
            cols = cloud_to_numpy(msg, ("x", "y", "z"))
        except ValueError as exc:
            self.warn(f"ignoring measurements: {exc}")
            return
        points = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
        new, self.known_contacts = points[self.known_contacts:], len(points)
        if self.loop is None or not self.loop.awaiting_contacts or stamp_ns(msg.header.stamp) != self.targets_stamp:
            return
        try:
            again = self.loop.record(contacts_on_grid(new, self.grid_camera()))
        except ProbeMDEError as exc:
            self.warn(f"measurements do not answer the targets: {exc}")
            again = self.loop.record(np.zeros((0, 3)))
        if again is not None:
            self.send(again)
        elif self.pending.latest() is not None:
            self.try_plan(self.pending.latest())

    def try_plan(self, stamp: int) -> None:
        """Act on the prediction of ``stamp`` once all its parts arrived and it includes our last contacts."""
        if self.loop is not None and self.loop.done:
            self.pending.forget(stamp, older_too=True)   # keep nothing once the session is over (--keep-alive)
            return
        ready = self.pending.complete(stamp)
        if ready is None or self.camera is None or (self.loop is not None and self.loop.awaiting_contacts):
            return                               # incomplete, or the arm has not answered yet: keep it
        prediction, status = ready
        if status.measurements_stamp_ns < self.targets_stamp:
            self.pending.forget(stamp)
            return                               # computed before the arm answered: wait for the next one
        self.pending.forget(stamp, older_too=True)
        t0 = time.perf_counter()
        if self.loop is None:
            self.loop, notes = live_loop(self.settings, prediction, self.camera, self.rng, self.ensemble)
            for note in notes:
                self.get_logger().info(note)
        values = {"probes": self.loop.attempts, "measurements": status.measurements, "prediction_stamp_ns": stamp,
                  "u_total": status.u_total,
                  "grid_points": self.loop.budget if self.settings.exhaustive_points else None}
        targets = self.loop.next_targets(with_inputs(prediction, self.loop), self.arm_probing_s)
        self.planner_ms_total += (time.perf_counter() - t0) * 1e3
        if targets is None:
            reason = REASON_EXHAUSTIVE if self.settings.exhaustive_points else self.loop.stop_reason
            self.publish_status(PHASE_DONE, **values, reason=reason)
            self.get_logger().info(f"done after {self.loop.attempts} probes ({reason}), {self.loop.contacts} "
                                   f"contacts, U_total {status.u_total:.3e} m^2")
            return
        if self.loop.history[-1].fallback:
            self.get_logger().warning("too few reachable pixels left in the predicted depth; planning over all")
        self.publish_status(PHASE_PROBING, **values)
        self.send(targets)

    def grid_camera(self):
        """The camera of the prediction grid (camera info of the depth image)."""
        return self.camera.scaled(*self.loop.grid_shape[::-1])

    def send(self, pixels: np.ndarray) -> None:
        """Publish targets (volatile) once an arm driver's reader is matched; until then they wait here."""
        rays = self.grid_camera().rays(pixels.astype(np.float64))
        now = self.get_clock().now().to_msg()
        self.targets_stamp = stamp_ns(now)
        self.sent_s = time.monotonic()
        self.unsent = numpy_to_cloud({"u": pixels[:, 0], "v": pixels[:, 1], "x": rays[:, 0], "y": rays[:, 1],
                                      "z": rays[:, 2]}, header(now))
        self.flush_targets()

    def flush_targets(self) -> None:
        if self.unsent is None:
            return
        if not self.arm_listens():
            if not self.warned_no_arm:
                self.get_logger().info("targets wait for an arm driver to subscribe to " + TOPICS["targets"])
                self.warned_no_arm = True
            return
        msg, self.unsent = self.unsent, None
        self.target_pub.publish(msg)
        self.diagnostics.update()

    def arm_listens(self) -> bool:
        """Every discovered reader of the targets is matched, and one of them is not a recorder or viewer."""
        readers = self.get_subscriptions_info_by_topic(TOPICS["targets"])
        return (self.target_pub.get_subscription_count() >= len(readers)
                and any(r.node_name not in WATCHERS for r in readers))


def main(args=None) -> int:
    return run_node(ProbePlanner, args)


if __name__ == "__main__":
    raise SystemExit(main())
