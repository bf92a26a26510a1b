"""SVGD probe planner: from the MDE server's outputs choose the next probe targets, 5 per iteration,
until the probe budget or the uncertainty threshold epsilon (the paper's problem definition) is met.

Targets go out as a PointCloud2 of (u, v) on the depth image grid and unit rays (x, y, z) in
camera_optical; the arm driver answers with a measurements cloud stamped like the targets, and the
next prediction computed from those measurements starts the next iteration.

With ``exhaustive: N`` (> 0) the node plans nothing: on the first prediction it lays a regular
grid of about N pixels over the pixels the arm can reach (reachability from the predicted depth;
the whole image if fewer than N are reachable), sends them in batches of ``exhaustive_batch``,
waiting for each batch's measurements like the normal loop, and reports 'done' (reason
'exhaustive') after the last - the physical-experiment protocol's exhaustive probing.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from probemde_core.arm import reachability_mask
from probemde_core.arm.config import load_arm_config
from probemde_core.exhaustive import exhaustive_grid
from probemde_core.planners import PLANNER_NAMES, make_planner
from probemde_core.prediction import Prediction

from ..conversions import (camera_from_info, header, image_to_numpy, numpy_to_cloud, stamp_ns,
                           status_array, status_values)
from ..node_util import EVENT_QOS, LATCHED_QOS, PREDICTION_QOS, STATUS_READER_QOS, TOPICS, declare, run_node


class ProbePlanner(Node):
    def __init__(self) -> None:
        super().__init__("probe_planner")
        self.strategy = declare(self, "strategy", "probemde", f"point-selection strategy: {', '.join(PLANNER_NAMES)}")
        if self.strategy not in PLANNER_NAMES:
            raise ValueError(f"unknown strategy '{self.strategy}' (expected one of {', '.join(PLANNER_NAMES)})")
        self.per_iteration = declare(self, "per_iteration", 5, "probe targets chosen per iteration", (1, 1000))
        self.iterations = declare(self, "iterations", 5, "planning iterations (budget = iterations x per_iteration)",
                                  (0, 1000))
        self.epsilon = declare(self, "epsilon", 0.0, "stop once U_total <= epsilon [m^2] (0 = use the budget only)",
                               (0.0, 1.0))
        seed = declare(self, "seed", 0, "seed of the planner's random generator", (0, 2**31 - 1))
        self.exhaustive = declare(self, "exhaustive", 0, "probe a grid of about N reachable points instead of "
                                  "planning (0 = off, the normal loop)", (0, 1_000_000))
        self.exhaustive_batch = declare(self, "exhaustive_batch", 25, "targets per batch in exhaustive mode",
                                        (1, 10000))
        if self.exhaustive:
            self.strategy = "exhaustive"
        self.reachable_only = declare(self, "reachable_only", True,
                                      "only choose pixels the simulated arm can reach (arm config below)")
        self.arm_config = load_arm_config(declare(self, "arm_config", "arm.yaml", "arm parameter file in config/")) \
            if self.reachable_only else None
        self.planner = None if self.exhaustive else make_planner(self.strategy)
        self.grid = None                         # exhaustive mode: every target pixel, and how many were sent
        self.sent = 0
        self.rng = np.random.default_rng(seed)
        self.camera = None
        self.images: dict[int, dict[str, np.ndarray]] = {}
        self.server_status: dict[int, dict[str, str]] = {}
        self.iteration = 0
        self.targets_stamp = 0                   # stamp of the last targets sent; 0 before the first
        self.attempted = None                    # (H, W) pixels already probed or tried
        self.done = False
        self.planner_ms_total = 0.0
        self.target_pub = self.create_publisher(PointCloud2, TOPICS["targets"], EVENT_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, TOPICS["status"], LATCHED_QOS)
        self.create_subscription(CameraInfo, TOPICS["depth_info"], self.on_info, PREDICTION_QOS)
        for key in ("depth", "variance", "gradient"):
            self.create_subscription(Image, TOPICS[key], lambda msg, k=key: self.on_image(k, msg), PREDICTION_QOS)
        self.create_subscription(DiagnosticArray, TOPICS["status"], self.on_status, STATUS_READER_QOS)
        self.publish_status("waiting", {})

    def publish_status(self, phase: str, values: dict) -> None:
        values = {"strategy": self.strategy, "iteration": self.iteration,
                  "planner_ms_total": f"{self.planner_ms_total:.2f}",
                  "budget": self.iterations * self.per_iteration, **values}
        self.status_pub.publish(status_array(self.get_clock().now().to_msg(), "probe_planner", phase, values))

    def on_info(self, msg: CameraInfo) -> None:
        try:
            self.camera = camera_from_info(msg)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring camera info: {exc}")

    def on_image(self, key: str, msg: Image) -> None:
        try:
            array = image_to_numpy(msg, "32FC1")
        except ValueError as exc:
            self.get_logger().warning(f"ignoring {key}: {exc}")
            return
        if key == "depth" and not np.isfinite(array).all():
            self.get_logger().warning("ignoring depth with non-finite values")
            return
        stamp = stamp_ns(msg.header.stamp)
        self.images.setdefault(stamp, {})[key] = array
        self.try_plan(stamp)

    def on_status(self, msg: DiagnosticArray) -> None:
        for name, phase, values in status_values(msg):
            if name == "probemde/mde_server" and phase == "predicted":
                stamp = int(values["image_stamp_ns"])
                self.server_status[stamp] = values
                self.try_plan(stamp)

    def try_plan(self, stamp: int) -> None:
        """Act on the prediction of ``stamp`` once all its parts arrived and it includes our last probes."""
        parts, status = self.images.get(stamp, {}), self.server_status.get(stamp)
        if self.done:
            self.forget(stamp, older_too=True)   # keep nothing once the session is over (--keep-alive)
            return
        if status is None or len(parts) < 3 or self.camera is None:
            return
        if int(status["measurements_stamp_ns"]) < self.targets_stamp:
            self.forget(stamp)
            return                               # computed before the arm answered: wait for the next one
        self.forget(stamp, older_too=True)
        u_total = float(status["u_total"])
        prediction = Prediction(depth=parts["depth"], variance=parts["variance"], u_total=u_total,
                                gradient=parts["gradient"])
        if self.exhaustive:
            self.probe_exhaustively(stamp, prediction, status)
            return
        probes = self.iteration * self.per_iteration
        values = {"probes": probes, "measurements": status["measurements"], "prediction_stamp_ns": stamp,
                  "u_total": status["u_total"]}
        if self.iteration >= self.iterations or u_total <= self.epsilon:
            self.done = True
            reason = "budget" if self.iteration >= self.iterations else "epsilon"
            self.publish_status("done", {**values, "reason": reason})
            self.get_logger().info(f"done after {probes} probes ({reason}), U_total {u_total:.3e} m^2")
            return
        h, w = prediction.depth.shape
        if self.attempted is None or self.attempted.shape != (h, w):
            self.attempted = np.zeros((h, w), dtype=bool)
        t0 = time.perf_counter()
        cam = self.camera.scaled(w, h)
        reachable = reachability_mask(cam, prediction.depth, self.arm_config) if self.reachable_only else None
        if reachable is not None and (reachable & ~self.attempted).sum() < self.per_iteration:
            self.get_logger().warning("too few reachable pixels left in the predicted depth; planning over all")
            reachable = None
        pixels = self.planner.select(prediction, self.attempted, self.per_iteration, self.rng, mask=reachable)
        self.planner_ms_total += (time.perf_counter() - t0) * 1e3
        self.attempted[pixels[:, 1], pixels[:, 0]] = True
        rays = cam.rays(pixels.astype(np.float64))
        now = self.get_clock().now().to_msg()
        self.targets_stamp = stamp_ns(now)
        self.iteration += 1
        self.publish_status("probing", values)
        self.target_pub.publish(numpy_to_cloud({"u": pixels[:, 0], "v": pixels[:, 1], "x": rays[:, 0],
                                                "y": rays[:, 1], "z": rays[:, 2]}, header(now)))

    def probe_exhaustively(self, stamp: int, prediction: Prediction, status: dict) -> None:
        """Exhaustive mode: the grid on the first prediction, then one batch per prediction, then done."""
        h, w = prediction.depth.shape
        cam = self.camera.scaled(w, h)
        if self.grid is None:
            reachable = reachability_mask(cam, prediction.depth, self.arm_config) if self.reachable_only else None
            if reachable is None or reachable.sum() < self.exhaustive:
                if reachable is not None:
                    self.get_logger().warning(f"only {int(reachable.sum())} pixels reachable in the predicted depth; "
                                              f"laying the grid over the whole image")
                reachable = np.ones((h, w), dtype=bool)
            self.grid = exhaustive_grid(reachable, self.exhaustive)
            self.get_logger().info(f"exhaustive probing: {len(self.grid)} grid points in batches of "
                                   f"{self.exhaustive_batch}")
        values = {"probes": self.sent, "measurements": status["measurements"], "prediction_stamp_ns": stamp,
                  "u_total": status["u_total"], "budget": len(self.grid), "grid_points": len(self.grid)}
        if self.sent >= len(self.grid):
            self.done = True
            self.publish_status("done", {**values, "reason": "exhaustive"})
            self.get_logger().info(f"done: {self.sent} grid points probed, {status['measurements']} measurements")
            return
        pixels = self.grid[self.sent:self.sent + self.exhaustive_batch]
        rays = cam.rays(pixels.astype(np.float64))
        now = self.get_clock().now().to_msg()
        self.targets_stamp = stamp_ns(now)
        self.sent += len(pixels)
        self.iteration += 1
        self.publish_status("probing", values)
        self.target_pub.publish(numpy_to_cloud({"u": pixels[:, 0], "v": pixels[:, 1], "x": rays[:, 0],
                                                "y": rays[:, 1], "z": rays[:, 2]}, header(now)))

    def forget(self, stamp: int, older_too: bool = False) -> None:
        for store in (self.images, self.server_status):
            for s in [s for s in store if s == stamp or (older_too and s < stamp)]:
                del store[s]


def main(args=None) -> int:
    return run_node(ProbePlanner, args)


if __name__ == "__main__":
    raise SystemExit(main())
