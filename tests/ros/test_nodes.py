"""The nodes over real DDS: another stack's plain subscriber gets /probemde/depth; bad input is survived; a best-effort
camera is read; /diagnostics, read-only parameters, /robot_description and URDF joint states."""
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String

from probemde_core.camera import PinholeCamera
from probemde_core.precision import PORTABLE_ENV
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene
from probemde_nodes import conversions as cv
from probemde_nodes.node_util import COMMAND_QOS, EVENT_QOS, LATCHED_QOS, PREDICTION_QOS, STREAM_QOS

from helpers import tiny_ensemble
from rosgraph import diagnostics_of, process_running, start_node, stop

RES = 32


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("weights"), (RES, RES))


def _with_info(got: dict) -> tuple | None:
    """A received depth image and the camera_info of its stamp, once both arrived (each topic's first message may
    be of another frame: the subscriptions match at different times)."""
    infos = {cv.stamp_ns(i.header.stamp): i for i in got["info"]}
    return next(((d, infos[cv.stamp_ns(d.header.stamp)]) for d in got["depth"] if cv.stamp_ns(d.header.stamp) in infos),
                None)


def test_independent_subscriber_receives_depth_and_camera_info(graph, weights, tmp_path):
    procs = [start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0"),
             start_node("mde_server", tmp_path, f"weights:={weights}")]
    try:
        got = {"depth": [], "info": []}
        node = graph.node("other_stack")           # written as another stack would: plain rclpy, default QoS depth 10
        node.create_subscription(Image, "/probemde/depth", got["depth"].append, 10)
        node.create_subscription(CameraInfo, "/probemde/camera_info", got["info"].append, 10)
        assert graph.wait_for(lambda: _with_info(got) is not None, 90, procs), "no depth and its camera_info in 90 s"
        msg, info = _with_info(got)
        assert msg.encoding == "32FC1" and msg.header.frame_id == "camera_optical"
        depth = cv.image_to_numpy(msg, "32FC1")
        assert depth.shape == (RES, RES) and np.isfinite(depth).all()
        assert 0.001 < depth.min() and depth.max() < 1.0, "plausible depths in metres"
        assert (info.width, info.height) == (RES, RES) and info.header.frame_id == "camera_optical"
    finally:
        stop(*procs)


def test_bad_messages_are_rejected_with_a_warning_and_the_server_keeps_running(graph, weights, tmp_path):
    server = start_node("mde_server", tmp_path, f"weights:={weights}")
    try:
        node = graph.node("bad_camera")
        img_pub = node.create_publisher(Image, "/camera/image_raw", STREAM_QOS)
        info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", STREAM_QOS)
        meas_pub = node.create_publisher(PointCloud2, "/probemde/measurements", EVENT_QOS)
        depths = []
        node.create_subscription(Image, "/probemde/depth", depths.append, 10)
        topics = ("/camera/image_raw", "/camera/camera_info", "/probemde/measurements")
        assert graph.wait_for(lambda: all(node.count_subscribers(t) > 0 for t in topics), 60, (server,))
        cam = PinholeCamera.from_fov(RES, RES)
        rgb = np.full((RES, RES, 3), 120, np.uint8)
        stamp = [0]

        def publish(image):
            stamp[0] += 1
            hdr = cv.header(Time(sec=stamp[0]))
            info_pub.publish(cv.camera_info(cam, hdr))
            img_pub.publish(image(hdr))

        def log():
            return (tmp_path / "mde_server.log").read_text()

        bad_images = [lambda h: cv.numpy_to_image(np.zeros((RES, RES), np.float32), "32FC1", h),      # encoding
                      lambda h: cv.numpy_to_image(np.zeros((RES + 4, RES, 3), np.uint8), "rgb8", h)]  # size

        def publish_bad_input():
            # the server ignores images until a camera info has arrived, callbacks of different topics are not
            # ordered, and it reads only the newest image (a one-frame queue), so one bad image goes out per round,
            # in turn, until every warning is in the log
            publish(bad_images[stamp[0] % len(bad_images)])
            meas_pub.publish(cv.numpy_to_cloud({"x": [np.nan], "y": [0.0], "z": [0.05]},           # NaN measurement
                                               cv.header(Time(sec=1))))

        def warned():
            text = log()
            if "encoding '32FC1'" in text and "does not match camera info" in text and "non-finite" in text:
                return True
            if time.monotonic() > next_send[0]:
                publish_bad_input()
                next_send[0] = time.monotonic() + 1.0
            return False

        next_send = [0.0]
        assert graph.wait_for(warned, 60, (server,)), log()
        publish(lambda h: cv.numpy_to_image(rgb, "rgb8", h))
        assert graph.wait_for(lambda: depths, 60, (server,)), "the server stopped answering after bad input"
        assert server.poll() is None
    finally:
        stop(server)


def test_a_best_effort_camera_gets_depth_and_diagnostics_report_the_camera(graph, weights, tmp_path):
    """Most camera drivers publish sensor-data QoS (best-effort): the server must read them. /diagnostics warns
    while there is no camera and says OK once depth flows; parameters refuse a runtime change they would ignore."""
    server = start_node("mde_server", tmp_path, f"weights:={weights}")
    try:
        node = graph.node("sensor_data_camera")
        diagnostics, depths = [], []
        node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
        node.create_subscription(Image, "/probemde/depth", depths.append, 10)
        assert graph.wait_for(lambda: diagnostics_of(diagnostics, "mde_server"), 90, (server,)), "no /diagnostics"
        first = diagnostics_of(diagnostics, "mde_server")[0]
        assert first.level == DiagnosticStatus.WARN and "no camera image" in first.message, first

        img_pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data)
        cam, rgb, stamp = PinholeCamera.from_fov(RES, RES), np.full((RES, RES, 3), 120, np.uint8), [0]

        def streaming():                                # a camera streams; best-effort may drop a frame
            stamp[0] += 1
            hdr = cv.header(Time(sec=stamp[0]))
            info_pub.publish(cv.camera_info(cam, hdr))
            img_pub.publish(cv.numpy_to_image(rgb, "rgb8", hdr))
            return bool(depths) and diagnostics_of(diagnostics, "mde_server")[-1].level == DiagnosticStatus.OK

        assert graph.wait_for(streaming, 60, (server,)), "a best-effort camera got no depth back"
        assert cv.image_to_numpy(depths[-1], "32FC1").shape == (RES, RES)
        assert "predicting depth" in diagnostics_of(diagnostics, "mde_server")[-1].message

        client = node.create_client(SetParameters, "/mde_server/set_parameters")
        assert graph.wait_for(client.service_is_ready, 30, (server,))
        future = client.call_async(SetParameters.Request(parameters=[
            Parameter("device", value="cuda:0").to_parameter_msg()]))
        assert graph.wait_for(future.done, 30, (server,))
        (result,) = future.result().results
        assert not result.successful and "read-only" in result.reason, result
    finally:
        stop(server)


def test_the_first_prediction_waits_for_the_named_readers(graph, weights, tmp_path):
    """first_readers: the server publishes nothing (and /diagnostics says why) until a node of that name reads
    /probemde/depth; the first depth a bystander gets comes after that reader appeared."""
    procs = [start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0"),
             start_node("mde_server", tmp_path, f"weights:={weights}", "first_readers:=late_reader")]
    try:
        node = graph.node("bystander")
        arrivals, diagnostics = [], []
        node.create_subscription(Image, "/probemde/depth", lambda m: arrivals.append(time.monotonic()), 10)
        node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)

        def waiting() -> bool:
            return any(st.level == DiagnosticStatus.WARN and "first prediction waits for" in st.message
                       and "the readers of late_reader" in st.message
                       for st in diagnostics_of(diagnostics, "mde_server"))

        assert graph.wait_for(waiting, 120, procs), [st.message for st in diagnostics_of(diagnostics, "mde_server")]
        assert not arrivals, "published before its first reader was there"
        appeared = time.monotonic()
        graph.node("late_reader").create_subscription(Image, "/probemde/depth", lambda m: None, 10)
        assert graph.wait_for(lambda: arrivals, 60, procs), "no depth after the named reader came"
        assert min(arrivals) >= appeared
    finally:
        stop(*procs)


def test_the_arm_driver_describes_the_robot_and_its_joint_states_use_its_joints(graph, tmp_path):
    """/robot_description holds the URDF of both arms; every joint state names all its movable joints, steadily and
    along the probes (robot_state_publisher can draw the arms); targets are volatile, so they are sent once the
    driver's reader is matched. Targets that come before any predicted depth wait (/diagnostics says so): no probe
    runs without the tube-body check."""
    procs = [start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0",
                        "seed:=200004"),
             start_node("arm_driver", tmp_path, "trace_samples:=3")]
    try:
        node = graph.node("robot_viewer")
        got = {"urdf": [], "joints": [], "measurements": [], "info": [], "diagnostics": []}
        node.create_subscription(String, "/robot_description", got["urdf"].append, LATCHED_QOS)
        node.create_subscription(JointState, "/arm/joint_states", got["joints"].append, 100)
        node.create_subscription(PointCloud2, "/probemde/measurements", got["measurements"].append, EVENT_QOS)
        node.create_subscription(CameraInfo, "/camera/camera_info", got["info"].append, 10)
        node.create_subscription(DiagnosticArray, "/diagnostics", got["diagnostics"].append, 10)
        targets = node.create_publisher(PointCloud2, "/probemde/probe_targets", COMMAND_QOS)
        depth = node.create_publisher(Image, "/probemde/depth", PREDICTION_QOS)
        variance = node.create_publisher(Image, "/probemde/variance", PREDICTION_QOS)
        assert graph.wait_for(lambda: got["urdf"] and got["info"] and targets.get_subscription_count() > 0, 90,
                              procs), "no robot description, camera or matched arm driver"
        root = ET.fromstring(got["urdf"][0].data)
        movable = {j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"}
        assert {"outer_rotation", "left_inner_bend_0"} <= movable and len(movable) > 8
        # before any probe, every movable joint of both arms in each message at joint_state_rate_hz (10 Hz), as
        # joint_state_broadcaster: robot_state_publisher places every link
        seen = len(got["joints"])
        assert graph.wait_for(lambda: len(got["joints"]) >= seen + 6, 10, procs), "no steady joint states"
        steady = got["joints"][seen:seen + 6]
        assert all(sorted(js.name) == sorted(movable) and len(js.position) == len(movable) for js in steady)
        spacing_s = np.diff([cv.stamp_ns(js.header.stamp) for js in steady]) / 1e9
        assert 0.05 < np.median(spacing_s) < 0.2, spacing_s
        cam = cv.camera_from_info(got["info"][0])
        pixels = np.array([[RES * 0.3, RES * 0.5], [RES * 0.7, RES * 0.5]])
        rays = cam.rays(pixels)
        stamp = Time(sec=42)
        targets.publish(cv.numpy_to_cloud({"u": pixels[:, 0], "v": pixels[:, 1], "x": rays[:, 0], "y": rays[:, 1],
                                           "z": rays[:, 2]}, cv.header(stamp)))

        def waiting_for_depth() -> bool:
            return any(st.level == DiagnosticStatus.WARN and "targets wait for predicted depth" in st.message
                       for st in diagnostics_of(got["diagnostics"], "arm_driver"))

        assert graph.wait_for(waiting_for_depth, 60, procs), \
            [st.message for st in diagnostics_of(got["diagnostics"], "arm_driver")]
        assert not any(m.header.stamp.sec == 42 for m in got["measurements"]), "probed without a depth to check"
        truth = render_frame(AirwayScene.from_seed(200004), RES, RES).depth     # a perfect prediction
        variance.publish(cv.numpy_to_image(np.zeros_like(truth, np.float32), "32FC1", cv.header(Time(sec=41))))
        depth.publish(cv.numpy_to_image(truth.astype(np.float32), "32FC1", cv.header(Time(sec=41))))
        assert graph.wait_for(lambda: any(m.header.stamp.sec == 42 for m in got["measurements"]), 300, procs), \
            (tmp_path / "arm_driver.log").read_text()[-2000:]
        assert any(js.position != steady[0].position for js in got["joints"]), "no joint states along the probes"
        for js in got["joints"]:
            assert set(js.name) <= movable and len(js.name) == len(js.position) > 4, js.name
            assert np.isfinite(js.position).all()
    finally:
        stop(*procs)


def test_where_tf2_msgs_is_installed_the_arm_driver_publishes_tf_on_dds(graph, tmp_path):
    """A full ROS install has tf2_msgs (no wheel exists): the arm driver then puts /tf_static and /tf of every
    moving frame of both arms on DDS, as robot_state_publisher would."""
    tf2 = pytest.importorskip("tf2_msgs.msg")
    driver = start_node("arm_driver", tmp_path)
    try:
        node = graph.node("tf_listener")
        got = {"tf": [], "static": []}
        node.create_subscription(tf2.TFMessage, "/tf", got["tf"].append, 10)
        node.create_subscription(tf2.TFMessage, "/tf_static", got["static"].append, LATCHED_QOS)
        assert graph.wait_for(lambda: got["tf"] and got["static"], 90, (driver,)), "no /tf or /tf_static on DDS"
        children = {t.child_frame_id for t in got["tf"][-1].transforms}
        assert {"outer_rotation_link", "left_outer_rotation_link"} <= children, children
        assert ("endoscope_tip", "camera_optical") in {(t.header.frame_id, t.child_frame_id)
                                                       for t in got["static"][0].transforms}
    finally:
        stop(driver)


def test_the_planner_holds_volatile_targets_until_an_arm_driver_listens(graph, weights, tmp_path):
    """Targets are volatile: planned with no arm driver around, they wait in the planner (and /diagnostics says
    why) and reach an arm driver that subscribes later."""
    procs = [start_node("scene_publisher", tmp_path, f"width:={RES}", f"height:={RES}", "rate_hz:=5.0"),
             start_node("mde_server", tmp_path, f"weights:={weights}"),
             start_node("probe_planner", tmp_path, f"weights:={weights}", "strategy:=random", "iterations:=1",
                        "reachable_only:=false")]
    try:
        node = graph.node("late_arm")
        diagnostics, targets = [], []
        node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)

        def waiting() -> bool:
            return any(st.level == DiagnosticStatus.WARN and "no arm driver subscribes" in st.message
                       for st in diagnostics_of(diagnostics, "probe_planner"))

        assert graph.wait_for(waiting, 120, procs), [st.message for st in diagnostics_of(diagnostics, "probe_planner")]
        node.create_subscription(PointCloud2, "/probemde/probe_targets", targets.append, COMMAND_QOS)
        assert graph.wait_for(lambda: targets, 30, procs), "the held targets never reached the late arm driver"
        assert len(cv.cloud_to_numpy(targets[0], ("u", "v"))["u"]) == 5
    finally:
        stop(*procs)


def test_depth_comes_at_the_cameras_size_and_the_planner_still_plans_on_the_ensembles_grid(graph, weights, tmp_path,
                                                                                          monkeypatch):
    """output_resolution:=camera: another stack gets depth, variance and camera info at the camera's 48x40; the
    gradient stays on the ensemble's 32x32 grid, where the planner's targets lie. A bad value stops the server
    with one line naming it, as does precision portable without the kernel pins in the node's environment."""
    for name in PORTABLE_ENV:
        monkeypatch.delenv(name, raising=False)
    for case, param, says in (("bad", "output_resolution:=huge", "output_resolution 'huge' is not one of"),
                              ("unpinned", "precision:=portable", "ATEN_CPU_CAPABILITY=default MKL_CBWR=COMPATIBLE")):
        (tmp_path / case).mkdir()
        bad = start_node("mde_server", tmp_path / case, f"weights:={weights}", param)
        assert bad.wait(timeout=120) != 0
        text = (tmp_path / case / "mde_server.log").read_text()
        assert says in text and "Traceback" not in text, text[-2000:]
    procs = [start_node("scene_publisher", tmp_path, "width:=48", "height:=40", "rate_hz:=5.0"),
             start_node("mde_server", tmp_path, f"weights:={weights}", "output_resolution:=camera"),
             start_node("probe_planner", tmp_path, f"weights:={weights}", "strategy:=random", "iterations:=1",
                        "reachable_only:=false")]
    try:
        node = graph.node("hires_stack")
        got = {"depth": [], "variance": [], "gradient": [], "info": [], "targets": [], "camera": []}
        for key, topic in (("depth", "/probemde/depth"), ("variance", "/probemde/variance"),
                           ("gradient", "/probemde/uncertainty_gradient")):
            node.create_subscription(Image, topic, got[key].append, 10)
        node.create_subscription(CameraInfo, "/probemde/camera_info", got["info"].append, 10)
        node.create_subscription(CameraInfo, "/camera/camera_info", got["camera"].append, qos_profile_sensor_data)
        node.create_subscription(PointCloud2, "/probemde/probe_targets", got["targets"].append, COMMAND_QOS)
        assert graph.wait_for(lambda: all(got.values()) and _with_info(got) is not None, 120, procs), \
            {k: len(v) for k, v in got.items()}
        depth = cv.image_to_numpy(got["depth"][0], "32FC1")
        assert depth.shape == (40, 48) and np.isfinite(depth).all() and depth.min() > 0
        assert cv.image_to_numpy(got["variance"][0], "32FC1").shape == (40, 48)
        assert cv.image_to_numpy(got["gradient"][0], "32FC1").shape == (RES, RES)
        info = _with_info(got)[1]
        assert cv.camera_from_info(info) == cv.camera_from_info(got["camera"][0])   # the camera's own intrinsics
        uv = cv.cloud_to_numpy(got["targets"][0], ("u", "v"))
        assert len(uv["u"]) == 5 and uv["u"].max() < RES and uv["v"].max() < RES
    finally:
        stop(*procs)


def test_a_node_hung_in_its_stop_exits_once_its_session_is_gone(tmp_path):
    """A node whose session was killed gets SIGINT (its orderly stop); one hung in that stop must not outlive the
    session: exit_when_orphaned ends it after the grace time. Here the child ignores SIGINT entirely."""
    child = ("import os, signal, time\n"
             "from probemde_nodes.node_util import exit_when_orphaned\n"
             "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
             "exit_when_orphaned(os.getppid(), grace_s=1.0, poll_s=0.1)\n"
             "print('ready', flush=True)\n"
             "while True:\n    time.sleep(1)\n")
    parent = ("import subprocess, sys, time\n"
              f"p = subprocess.Popen([sys.executable, '-c', {child!r}], stdout=subprocess.PIPE, text=True)\n"
              "assert p.stdout.readline().strip() == 'ready'\n"
              "print(p.pid, flush=True)\n"
              "time.sleep(600)\n")
    session = subprocess.Popen([sys.executable, "-c", parent], stdout=subprocess.PIPE, text=True)
    try:
        pid = int(session.stdout.readline())
        session.kill()                                     # SIGKILL: like a killed `probemde session`
        session.wait(timeout=30)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and process_running(pid):
            time.sleep(0.1)
        assert not process_running(pid), "a hung child outlived its killed parent"
    finally:
        if session.poll() is None:
            session.kill()

