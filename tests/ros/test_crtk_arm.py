"""The CRTK arm driver over real DDS, driving the simulated CRTK device: its contacts equal the simulated arm
driver's probes of the same targets within the servo step, and a silent device stops the probe, is held and
reported, and loses no target."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Empty

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.body import seen_tissue
from probemde_core.arm.probe import SimulatedArm, probe_target
from probemde_core.arm.touch import measured_contact
from probemde_core.arm.workspace import assign_arms, reachability_mask
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.scene import render_frame
from probemde_core.wire.contract import TOPICS, ArmStatus
from probemde_core.wire.messages import status_records
from probemde_nodes import conversions as cv
from probemde_nodes.node_util import COMMAND_QOS, EVENT_QOS, PREDICTION_QOS, STATUS_READER_QOS

from rosgraph import Graph, diagnostics_of, isolate_domain, start_node, stop

RES = 32
SCENE = 200004
#: a faster trace than the config's and a device four times faster than real time (a shorter test); the servo step
#: is the trace speed over the control rate
TRACE_SPEED_M_S = 0.004
RATE_HZ = 100.0
SPEEDUP = 4


class Rig:
    """Scene publisher, simulated CRTK device, CRTK driver; a test node that feeds maps and targets."""

    def __init__(self, graph: Graph, tmp_path, procs: list, *device_params: str):
        self.graph = graph
        self.procs = procs                     # the fixture stops them, whatever happens here
        procs += (start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0",
                                 f"seed:={SCENE}"),
                      start_node("sim_crtk_arm", tmp_path, f"rate_hz:={RATE_HZ}", f"real_time_factor:={SPEEDUP}",
                                 *device_params),
                      start_node("crtk_arm_driver", tmp_path, f"rate_hz:={RATE_HZ}", "max_speed_m_s:=0.1",
                                 f"trace_speed_m_s:={TRACE_SPEED_M_S}", "transit:=direct"))
        self.procs = tuple(procs)
        self.log = tmp_path / "crtk_arm_driver.log"
        node = self.node = graph.node("crtk_probe_test")
        self.got = {"measurements": [], "diagnostics": [], "status": [], "info": [], "holds": []}
        node.create_subscription(PointCloud2, TOPICS["measurements"], self.got["measurements"].append, EVENT_QOS)
        node.create_subscription(DiagnosticArray, TOPICS["diagnostics"], self.got["diagnostics"].append, 50)
        node.create_subscription(DiagnosticArray, TOPICS["status"], self.got["status"].append, STATUS_READER_QOS)
        node.create_subscription(CameraInfo, TOPICS["camera_info"], self.got["info"].append, 10)
        node.create_subscription(Empty, "/ves/right/hold", self.got["holds"].append, 10)
        self.poses = []
        node.create_subscription(PoseStamped, "/ves/right/measured_cp", self.poses.append, 10)
        self.targets = node.create_publisher(PointCloud2, TOPICS["targets"], COMMAND_QOS)
        self.depth = node.create_publisher(Image, TOPICS["depth"], PREDICTION_QOS)
        self.variance = node.create_publisher(Image, TOPICS["variance"], PREDICTION_QOS)
        assert self.wait(lambda: self.got["info"] and self.targets.get_subscription_count() > 0 and self.poses,
                         120), "no camera, matched CRTK driver or device"
        self.camera = cv.camera_from_info(self.got["info"][0])
        self.scene = AirwayScene.from_seed(SCENE)
        self.truth = render_frame(self.scene, RES, RES).depth.astype(np.float64)

    def wait(self, condition, timeout: float = 120) -> bool:
        return self.graph.wait_for(condition, timeout, self.procs)

    def probe(self, pixels: np.ndarray, sec: int):
        """Send the true depth as the map and the targets; the measurements that answer them."""
        hdr = cv.header(Time(sec=sec))
        self.variance.publish(cv.numpy_to_image(np.zeros_like(self.truth, np.float32), "32FC1", hdr))
        self.depth.publish(cv.numpy_to_image(self.truth.astype(np.float32), "32FC1", hdr))
        rays = self.camera.rays(pixels)
        self.targets.publish(cv.numpy_to_cloud({"u": pixels[:, 0], "v": pixels[:, 1], "x": rays[:, 0],
                                                "y": rays[:, 1], "z": rays[:, 2]}, hdr))
        found = lambda: next((m for m in self.got["measurements"] if m.header.stamp.sec == sec), None)  # noqa: E731
        assert self.wait(lambda: found() is not None, 240), self.log.read_text()[-3000:]
        cols = cv.cloud_to_numpy(found(), ("x", "y", "z", "u", "v"))
        return np.stack([cols[k] for k in ("u", "v", "z")], 1).astype(np.float64)

    def arm_status(self) -> ArmStatus | None:
        records = [r for m in self.got["status"] for r in status_records(m, lambda e: None)
                   if isinstance(r, ArmStatus)]
        return records[-1] if records else None

    def outcomes(self) -> dict:
        status = self.arm_status()
        return {} if status is None else status.outcome_counts

    def diagnosed(self, level: bytes, *words: str) -> bool:
        return any(st.level == level and all(w in st.message for w in words)
                   for st in diagnostics_of(self.got["diagnostics"], "crtk_arm_driver"))

    def reachable(self, n: int, seed: int = 0) -> np.ndarray:
        v, u = np.nonzero(reachability_mask(self.camera, self.truth))
        pick = np.random.default_rng(seed).choice(len(u), size=n, replace=False)
        return np.stack([u[pick], v[pick]], 1).astype(np.float64)


@pytest.fixture()
def rig_factory(tmp_path):
    isolate_domain()
    graph = Graph()
    procs = []

    def make(*device_params: str) -> Rig:
        return Rig(graph, tmp_path, procs, *device_params)

    try:
        yield make
    finally:
        stop(*procs)
        graph.close()


def direct_contacts(rig: Rig, pixels: np.ndarray) -> dict[int, np.ndarray]:
    """The simulated arm driver's contacts (u, v, depth) of the same targets: the same arms (model errors drawn from
    the device's seed 0 in the same order), the true depth as the map, each target on the arm the driver picks."""
    cfgs = load_arm_configs(["arm.yaml", "arm_left.yaml"])
    rng = np.random.default_rng(0)
    arms = [SimulatedArm(c, rng) for c in cfgs]
    tissue = seen_tissue(rig.camera, rig.truth, cfgs, std_m=None)
    assigned = assign_arms(rig.camera, pixels, cfgs, tissue=tissue)
    out = {}
    for i, px in enumerate(pixels):
        res = probe_target(rig.scene, rig.camera, px, arms[assigned[i]], rng, tissue, "standoff", "direct")
        c = measured_contact(res, rig.camera)
        if c is not None:
            out[i] = c
    return out


def test_crtk_contacts_equal_the_simulated_drivers_within_the_servo_step(rig_factory):
    rig = rig_factory()
    pixels = rig.reachable(4, seed=3)
    got = rig.probe(pixels, 100)
    want = direct_contacts(rig, pixels)
    assert len(want) >= 3 and len(got) >= len(want) - 1, (got, want, rig.log.read_text()[-2000:])
    step_m = TRACE_SPEED_M_S / RATE_HZ
    # the device's own noise (encoders ~20 um at the tip) and model errors are drawn afresh: step + 5 sigma
    tolerance_m = step_m + 1e-4
    matched = 0
    for u, v, z in got:
        i = int(np.argmin(np.hypot(pixels[:, 0] - u, pixels[:, 1] - v)))
        if i in want:
            matched += 1
            assert abs(z - want[i][2]) <= tolerance_m, (i, z, want[i], step_m)
    assert matched >= 3, (got, want)
    assert rig.wait(lambda: rig.outcomes().get("contact") == len(got), 30), rig.arm_status()


def test_a_silent_device_is_held_reported_and_loses_no_target(rig_factory):
    """The device stops publishing once driven 0.3 s: the probe under way is a device fault (the watchdog), the
    device is held, /diagnostics says ERROR, and every target is answered with its outcome. (Error states and
    overshoot, with the same device core: tests/core/test_crtk_probe.py.)"""
    rig = rig_factory("fault_silent_after_s:=0.3")
    pixels = rig.reachable(3, seed=4)
    got = rig.probe(pixels, 200)
    assert len(got) == 0, "contacts from a silent device"
    assert rig.wait(lambda: sum(rig.outcomes().values()) == len(pixels), 30), rig.outcomes()
    assert rig.outcomes().get("device_fault", 0) >= 1, rig.outcomes()
    assert rig.wait(lambda: rig.diagnosed(DiagnosticStatus.ERROR, "arm fault", "no measured_cp"), 30), \
        [st.message for st in diagnostics_of(rig.got["diagnostics"], "crtk_arm_driver")]
    assert rig.wait(lambda: len(rig.got["holds"]) >= 1, 10), "the device was not held"
