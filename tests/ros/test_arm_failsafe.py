"""The arm driver over real DDS never trusts a tissue map it should not, and its work is bounded: an invalid map
(all-NaN, all-zero, negative, wrong size, stale, or one whose MDE server status gives a sanity figure beyond the
driver's limits) refuses the batch with the reason, so does an oversized batch;
a stop message or a newer batch cancels a long batch between probes and the driver answers it; its parameter
services answer while it probes."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import ListParameters
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String

from probemde_core.arm.workspace import reachability_mask
from probemde_core.wire.contract import PHASE_PROBING, TOPICS, ArmStatus, PlannerStatus, ServerStatus
from probemde_core.wire.messages import status_records
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_nodes import conversions as cv
from probemde_nodes.node_util import COMMAND_QOS, EVENT_QOS, LATCHED_QOS, PREDICTION_QOS, STATUS_READER_QOS

from rosgraph import Graph, diagnostics_of, isolate_domain, start_node, stop

RES = 32
SCENE = 200004
MAX_TARGETS = 40


class Driver:
    """A scene publisher and an arm driver, and a test node that feeds maps and targets and records the answers."""

    def __init__(self, graph: Graph, tmp_path, *params: str):
        self.graph = graph
        self.procs = (start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0",
                                 f"seed:={SCENE}"),
                      start_node("arm_driver", tmp_path, "trace_samples:=2", f"max_targets_per_batch:={MAX_TARGETS}",
                                 "joint_state_rate_hz:=0.0", *params))   # joint states only along probes
        self.log = tmp_path / "arm_driver.log"
        node = self.node = graph.node("failsafe_probe")
        self.got = {"measurements": [], "diagnostics": [], "status": [], "joints": [], "info": []}
        node.create_subscription(PointCloud2, TOPICS["measurements"], self.got["measurements"].append, EVENT_QOS)
        node.create_subscription(DiagnosticArray, TOPICS["diagnostics"], self.got["diagnostics"].append, 50)
        node.create_subscription(DiagnosticArray, TOPICS["status"], self.got["status"].append, STATUS_READER_QOS)
        node.create_subscription(JointState, TOPICS["joint_states"], self.got["joints"].append, 100)
        node.create_subscription(CameraInfo, TOPICS["camera_info"], self.got["info"].append, 10)
        self.targets = node.create_publisher(PointCloud2, TOPICS["targets"], COMMAND_QOS)
        self.depth = node.create_publisher(Image, TOPICS["depth"], PREDICTION_QOS)
        self.variance = node.create_publisher(Image, TOPICS["variance"], PREDICTION_QOS)
        self.stop = node.create_publisher(String, TOPICS["stop"], COMMAND_QOS)
        self.planner = node.create_publisher(DiagnosticArray, TOPICS["status"], LATCHED_QOS)
        assert self.wait(lambda: self.got["info"] and self.targets.get_subscription_count() > 0
                         and self.stop.get_subscription_count() > 0, 90), "no camera or matched arm driver"
        self.camera = cv.camera_from_info(self.got["info"][0])
        self.truth = render_frame(AirwayScene.from_seed(SCENE), RES, RES).depth.astype(np.float32)

    def wait(self, condition, timeout: float = 120) -> bool:
        return self.graph.wait_for(condition, timeout, self.procs)

    def publish_map(self, depth: np.ndarray, sec: int, variance: np.ndarray | None = None) -> None:
        hdr = cv.header(Time(sec=sec))
        var = np.zeros_like(depth) if variance is None else variance
        self.variance.publish(cv.numpy_to_image(var.astype(np.float32), "32FC1", hdr))
        self.depth.publish(cv.numpy_to_image(depth.astype(np.float32), "32FC1", hdr))

    def plan(self, pixels: np.ndarray, depth: np.ndarray, map_sec: int, targets_sec: int,
             sanity: tuple[float, float, float] | None = None) -> None:
        """As the planner and the MDE server do: a planner status naming the prediction (stamp ``map_sec``) the
        targets are planned from, with ``sanity`` the server's status of that prediction and its figure (touch
        residual median, max, U ratio) in the same message, the targets, and that prediction's map (last: the
        driver waits for it)."""
        planned = PlannerStatus(phase=PHASE_PROBING, strategy="random", iteration=1, planner_ms_total=0.0, budget=100,
                                probes=0, measurements=0, prediction_stamp_ns=map_sec * 10**9, u_total=0.0)
        msg = cv.status_message(Time(sec=targets_sec), planned)
        if sanity is not None:
            served = ServerStatus(image_stamp_ns=map_sec * 10**9, measurements=25, measurements_stamp_ns=1,
                                  u_total=1e-6, predict_ms=1.0, computed=True, touch_residual_median=sanity[0],
                                  touch_residual_max=sanity[1], u_ratio=sanity[2])
            msg.status += cv.status_message(Time(sec=targets_sec), served).status
        self.planner.publish(msg)
        if sanity is not None:                 # the server's status goes out before its maps
            assert self.wait(lambda: any(m.header.stamp.sec == targets_sec and len(m.status) == 2
                                         for m in self.got["status"]), 30)
        self.publish_targets(pixels, targets_sec)
        self.publish_map(depth, map_sec)

    def publish_targets(self, pixels: np.ndarray, sec: int) -> None:
        rays = self.camera.rays(np.asarray(pixels, dtype=np.float64))
        self.targets.publish(cv.numpy_to_cloud({"u": pixels[:, 0], "v": pixels[:, 1], "x": rays[:, 0],
                                                "y": rays[:, 1], "z": rays[:, 2]}, cv.header(Time(sec=sec))))

    def answer(self, sec: int, timeout: float = 120):
        """The measurements cloud that answers the targets stamped ``sec`` (failing with the driver's log)."""
        found = lambda: next((m for m in self.got["measurements"] if m.header.stamp.sec == sec), None)  # noqa: E731
        assert self.wait(lambda: found() is not None, timeout), self.log.read_text()[-3000:]
        return found()

    def arm_status(self) -> ArmStatus:
        """The arm driver's last status (one must have come: wait with ``has_status`` first)."""
        records = [r for m in self.got["status"] for r in status_records(m, lambda e: None)
                   if isinstance(r, ArmStatus)]
        assert records, "no arm driver status received"
        return records[-1]

    def has_status(self, condition) -> bool:
        """Whether an arm driver status has come and the last one meets ``condition`` (for ``wait``: the status
        may still be on its way when the answer or the diagnostics are in)."""
        records = [r for m in self.got["status"] for r in status_records(m, lambda e: None)
                   if isinstance(r, ArmStatus)]
        return bool(records) and bool(condition(records[-1]))

    def diagnosed(self, level: bytes, *words: str) -> bool:
        return any(st.level == level and all(w in st.message for w in words)
                   for st in diagnostics_of(self.got["diagnostics"], "arm_driver"))

    def messages(self) -> list[str]:
        return [st.message for st in diagnostics_of(self.got["diagnostics"], "arm_driver")]

    def reachable(self, n: int, seed: int = 0) -> np.ndarray:
        v, u = np.nonzero(reachability_mask(self.camera, self.truth.astype(np.float64)))
        pick = np.random.default_rng(seed).choice(len(u), size=n, replace=len(u) < n)
        return np.stack([u[pick], v[pick]], 1).astype(np.float64)


@pytest.fixture()
def driver(tmp_path):
    isolate_domain()
    graph = Graph()
    d = None
    try:
        d = Driver(graph, tmp_path)
        yield d
    finally:
        if d is not None:
            stop(*d.procs)
        graph.close()


@pytest.fixture()
def strict_driver(tmp_path):
    """An arm driver whose touch-residual limit a normal prediction's figure exceeds."""
    isolate_domain()
    graph = Graph()
    d = None
    try:
        d = Driver(graph, tmp_path, f"map_max_touch_residual:={STRICT_RESIDUAL}")
        yield d
    finally:
        if d is not None:
            stop(*d.procs)
        graph.close()


#: the strict driver's map_max_touch_residual: below a normal prediction's median touch residual
STRICT_RESIDUAL = 0.01


def contacts(msg) -> int:
    return len(cv.cloud_to_numpy(msg, ("x",))["x"])


def test_an_invalid_or_stale_map_refuses_the_batch_with_its_reason(driver):
    """Each bad map in turn is the newest: the targets planned on it are answered at once with no new contacts,
    counted as refused, and /diagnostics says ERROR with the reason. A valid map then probes again."""
    truth, px = driver.truth, driver.reachable(2)
    cases = [("all-NaN", np.full_like(truth, np.nan), 1, "hold a depth"),
             ("all-zero", np.zeros_like(truth), 1, "hold a depth"),
             ("negative", -truth, 1, "outside"),
             ("wrong size", truth[:, : RES // 2], 1, "does not fit the camera"),
             ("stale", truth, 60, "stale")]
    for k, (name, depth, age_s, reason) in enumerate(cases):
        sec = 1000 * (k + 1)
        driver.plan(px, depth, sec, sec + age_s)
        answer = driver.answer(sec + age_s)
        assert contacts(answer) == 0, f"{name}: probed on an invalid map"
        assert driver.wait(lambda: driver.diagnosed(DiagnosticStatus.ERROR, "refused 2 target(s)", reason), 30), \
            (name, driver.messages())
        assert driver.wait(lambda: driver.has_status(lambda s: s.outcome_counts.get("refused") == 2 * (k + 1)), 30), \
            (name, driver.arm_status())
    assert driver.arm_status().probes == 0 and not driver.got["joints"], "a probe ran on an invalid map"
    assert "refusing 2 target(s): no valid tissue map" in driver.log.read_text()
    driver.plan(px, truth, 9000, 9001)                                 # a valid map: probing goes on
    assert contacts(driver.answer(9001)) >= 1, driver.log.read_text()[-3000:]
    assert driver.wait(lambda: driver.has_status(lambda s: s.probes == 2), 30), driver.arm_status()


def test_an_oversized_batch_is_refused_whole(driver):
    driver.plan(driver.reachable(MAX_TARGETS + 1), driver.truth, 500, 501)
    assert contacts(driver.answer(501, 60)) == 0
    assert driver.wait(lambda: driver.diagnosed(DiagnosticStatus.ERROR, f"{MAX_TARGETS + 1} targets in one batch",
                                                f"max_targets_per_batch: {MAX_TARGETS}"), 30), driver.messages()
    assert driver.wait(lambda: driver.has_status(lambda s: s.outcome_counts.get("refused") == MAX_TARGETS + 1), 30)
    assert not driver.got["joints"]


def test_a_long_batch_answers_its_parameter_services_and_stops_on_request(driver):
    """While a long batch probes, list_parameters is answered; a newer batch cancels the first between probes
    (answered with what it probed), /probemde/stop cancels the second; both are answered long before their end."""
    n = MAX_TARGETS
    driver.plan(driver.reachable(n, seed=1), driver.truth, 700, 701)
    assert driver.wait(lambda: len(driver.got["joints"]) > 0, 120), driver.log.read_text()[-3000:]
    client = driver.node.create_client(ListParameters, "/arm_driver/list_parameters")
    assert driver.wait(client.service_is_ready, 30)
    future = client.call_async(ListParameters.Request())
    assert driver.wait(future.done, 30), "list_parameters unanswered while probing"
    assert "max_targets_per_batch" in future.result().result.names
    assert not any(m.header.stamp.sec == 701 for m in driver.got["measurements"]), "the batch ended too soon"

    driver.publish_targets(driver.reachable(n, seed=2), 702)                  # a newer batch
    first = driver.answer(701, 60)
    assert driver.wait(lambda: driver.has_status(lambda s: s.outcome_counts.get("cancelled", 0) > 0), 30)
    cancelled = driver.arm_status().outcome_counts["cancelled"]
    assert 0 < cancelled < n
    assert driver.wait(lambda: driver.has_status(lambda s: s.probes > n - cancelled), 120)   # the newer batch probes
    assert driver.arm_status().phase == PHASE_PROBING
    driver.stop.publish(String(data="test"))
    second = driver.answer(702, 60)
    assert driver.wait(lambda: driver.has_status(lambda s: s.outcome_counts["cancelled"] > cancelled), 30), \
        driver.log.read_text()[-3000:]
    status = driver.arm_status()
    assert status.probes < 2 * n and status.probes + status.outcome_counts["cancelled"] == 2 * n
    assert contacts(second) >= contacts(first)                     # all contacts so far, none lost
    assert "stopped on /probemde/stop (test)" in driver.log.read_text()


def test_a_map_whose_server_sanity_figure_exceeds_a_limit_refuses_the_batch(strict_driver):
    """The MDE server's status for the map's stamp carries its sanity figure: one beyond the driver's limits (a
    normal figure against a tiny map_max_touch_residual; a U ratio beyond the default map_max_u_ratio) refuses the
    batch with the figure and the limit, a figure within them lets it probe. As in a session, the server's first
    figures come before the first targets (its zero-touch prediction's), so the driver knows to expect them."""
    driver, truth, px = strict_driver, strict_driver.truth, strict_driver.reachable(2)
    passing = (0.005, 0.2, 0.3)
    driver.plan(px, truth, 500, 501, passing)                          # within the limits: it probes
    touched = contacts(driver.answer(501))                             # answers carry every contact so far
    assert touched >= 1, driver.log.read_text()[-3000:]
    assert driver.wait(lambda: driver.has_status(lambda s: s.probes == 2), 30), driver.arm_status()
    cases = [((0.03, 0.2, 0.3), f"max_touch_residual {STRICT_RESIDUAL:g}"), ((0.005, 0.2, 3.0), "max_u_ratio 1.5")]
    for k, (sanity, reason) in enumerate(cases):
        sec = 1000 * (k + 1)
        driver.plan(px, truth, sec, sec + 1, sanity)
        assert contacts(driver.answer(sec + 1)) == touched, f"{sanity}: probed on a map that fails its sanity figure"
        assert driver.wait(lambda: driver.diagnosed(DiagnosticStatus.ERROR, "refused 2 target(s)", "sanity figure",
                                                    reason), 30), (sanity, driver.messages())
        assert driver.wait(lambda: driver.has_status(lambda s: s.outcome_counts.get("refused") == 2 * (k + 1)), 30)
    assert driver.arm_status().probes == 2, "a probe ran on a refused map"
    driver.plan(px, truth, 9000, 9001, passing)                        # within the limits again: probing goes on
    assert contacts(driver.answer(9001)) > touched, driver.log.read_text()[-3000:]
    assert driver.wait(lambda: driver.has_status(lambda s: s.probes == 4), 30), driver.arm_status()
