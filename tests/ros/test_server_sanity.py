"""The map the arm trusts, over real DDS: the MDE server publishes each prediction's map-sanity figure in its status
(the neutral figure without touches; with touches, the residual of the depth it published at the touched pixels and
its U_total over the zero-touch one), and /diagnostics warns naming the figure and the limit it exceeds."""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from probemde_core.wire.contract import TOPICS, ServerStatus
from probemde_core.model.map_sanity import touch_residuals
from probemde_core.wire.messages import status_records
from probemde_nodes import conversions as cv
from probemde_nodes.node_util import EVENT_QOS, PREDICTION_QOS, STATUS_READER_QOS

from helpers import tiny_ensemble
from rosgraph import diagnostics_of, start_node, stop

RES = 32
#: the server's sanity_max_touch_residual in the test: any prediction with a touch exceeds it
TINY_LIMIT = 1e-6


def test_the_server_publishes_the_map_sanity_figure_and_warns_beyond_its_limit(graph, tmp_path):
    weights = tiny_ensemble(tmp_path / "weights", (RES, RES))
    procs = (start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0"),
             start_node("mde_server", tmp_path, f"weights:={weights}", f"sanity_max_touch_residual:={TINY_LIMIT}"))
    try:
        node = graph.node("sanity_probe")
        got = {"status": [], "depth": [], "info": [], "diagnostics": []}
        node.create_subscription(DiagnosticArray, TOPICS["status"], got["status"].append, STATUS_READER_QOS)
        node.create_subscription(Image, TOPICS["depth"], got["depth"].append, PREDICTION_QOS)
        node.create_subscription(CameraInfo, TOPICS["camera_info"], got["info"].append, 10)
        node.create_subscription(DiagnosticArray, TOPICS["diagnostics"], got["diagnostics"].append, 50)
        measurements = node.create_publisher(PointCloud2, TOPICS["measurements"], EVENT_QOS)

        def statuses(n: int) -> list[ServerStatus]:
            return [r for m in got["status"] for r in status_records(m, lambda e: None)
                    if isinstance(r, ServerStatus) and r.measurements == n]

        def log() -> str:
            return (tmp_path / "mde_server.log").read_text()[-3000:]

        assert graph.wait_for(lambda: statuses(0) and got["info"], 120, procs), log()
        plain = statuses(0)[-1]
        assert (plain.touch_residual_median, plain.touch_residual_max, plain.u_ratio) == (0.0, 0.0, 1.0)

        camera = cv.camera_from_info(got["info"][-1])
        pixels = np.array([[4.0, 5.0], [16.0, 16.0], [27.0, 9.0], [10.0, 25.0], [22.0, 28.0]])
        touched = np.array([0.08, 0.02, 0.05, 0.12, 0.03])           # metres: far from a 4 cm prediction
        rays = camera.rays(pixels)
        points = rays * (touched / rays[:, 2])[:, None]
        measurements.publish(cv.numpy_to_cloud({"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
                                                "u": pixels[:, 0], "v": pixels[:, 1]}, cv.header(Time(sec=1))))

        def touched_pair():
            """A status of the prediction from the five touches and the depth it published with that stamp."""
            depths = {cv.stamp_ns(d.header.stamp): d for d in got["depth"]}
            return next(((s, depths[s.image_stamp_ns]) for s in statuses(len(pixels)) if s.image_stamp_ns in depths),
                        None)

        assert graph.wait_for(lambda: touched_pair() is not None, 120, procs), log()
        status, depth_msg = touched_pair()
        depth = cv.image_to_numpy(depth_msg, "32FC1").astype(np.float64)
        expected = touch_residuals(depth, np.column_stack([pixels, touched]), (RES, RES))
        assert len(expected) == len(pixels) and np.isfinite(expected).all()
        assert status.touch_residual_median == pytest.approx(np.median(expected), abs=2e-4), (status, expected)
        assert status.touch_residual_max == pytest.approx(expected.max(), abs=2e-4), (status, expected)
        assert status.touch_residual_max > 0.1                         # the touches disagree with the prediction
        assert status.u_ratio == pytest.approx(status.u_total / plain.u_total, rel=1e-3), (status, plain)

        def warned() -> bool:
            return any(st.level == DiagnosticStatus.WARN and "touch residual" in st.message
                       and f"max_touch_residual {TINY_LIMIT:g}" in st.message
                       for st in diagnostics_of(got["diagnostics"], "mde_server"))

        assert graph.wait_for(warned, 60, procs), [st.message for st in diagnostics_of(got["diagnostics"],
                                                                                         "mde_server")]
    finally:
        stop(*procs)
