"""A real camera over real DDS: the MDE server reads compressed (PNG) images and a calibration YAML and publishes the
depth it publishes for the raw images; a distorted calibration's images are undistorted, its depth published for
the undistorted camera (no distortion, the calibration's K); a session runs on compressed images and a calibration
file."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from probemde_core.camera import PinholeCamera
from probemde_core.camera_calibration import CameraCalibration, save_calibration
from probemde_core.sim.airway import AirwayScene
from probemde_core.sim.scene import render_frame
from probemde_nodes import conversions as cv
from probemde_nodes.node_util import PREDICTION_QOS

from helpers import tiny_ensemble
from rosgraph import stop

RES = 32


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("weights"), (RES, RES))


def server(log_dir: Path, name: str, *params: str) -> subprocess.Popen:
    """An MDE server named ``name`` whose outputs (and the camera info it publishes) are remapped under /<name>/, so
    several run side by side on one camera."""
    cmd = [sys.executable, "-m", "probemde_nodes.nodes.mde_server", "--ros-args", "-r", f"__node:={name}"]
    remaps = {"/probemde/depth": "depth", "/probemde/camera_info": "depth_info"}
    if any(p.startswith("camera_info_file:=") for p in params):     # it publishes the camera info, not reads it
        remaps["/camera/camera_info"] = "camera_info"
    for src, dst in remaps.items():
        cmd += ["-r", f"{src}:=/{name}/{dst}"]
    for p in params:
        cmd += ["-p", p]
    log = open(log_dir / f"{name}.log", "w")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def stream_until(graph, procs, node, got: dict, want: list[str], rgb: np.ndarray, camera: PinholeCamera) -> None:
    """Publish the frame (raw, PNG-compressed, camera info) with one stamp until every topic in ``want`` has a
    message of that stamp (best-effort readers may drop a frame)."""
    pubs = {"raw": node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data),
            "compressed": node.create_publisher(CompressedImage, "/camera/image_raw/compressed",
                                                qos_profile_sensor_data),
            "info": node.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data)}
    hdr = cv.header(Time(sec=7))
    raw, png = cv.numpy_to_image(rgb, "rgb8", hdr), cv.numpy_to_compressed(rgb, "png", hdr)

    def arrived() -> bool:
        if all(got[k] for k in want):
            return True
        pubs["info"].publish(cv.camera_info(camera, hdr))
        pubs["raw"].publish(raw)
        pubs["compressed"].publish(png)
        return False

    assert graph.wait_for(arrived, 90, procs), f"no {[k for k in want if not got[k]]} in 90 s"


def subscribe(node, got: dict, key: str, msg_type, topic: str, qos=PREDICTION_QOS) -> None:
    got[key] = []
    node.create_subscription(msg_type, topic, lambda m: got[key].append(m) if m.header.stamp.sec == 7 else None, qos)


def test_compressed_png_gives_the_raw_depth_and_a_distorted_calibration_is_undistorted(graph, weights, tmp_path):
    """Three servers on one camera: raw images; PNG with a calibration file (the raw depth to the bit, the file's
    camera info published stamped like the image); raw images with a distorted calibration file (undistorted
    first: other depth, published for the undistorted camera)."""
    frame = render_frame(AirwayScene.from_seed(200001), RES, RES)
    calib = save_calibration(CameraCalibration.from_pinhole(frame.camera), tmp_path / "camera.yaml")
    k = tuple(frame.camera.k_matrix.reshape(-1))
    lens = CameraCalibration(RES, RES, k, "plumb_bob", (-0.35, 0.12, 0.0, 0.0, 0.0), camera_name="endoscope")
    lens_file = save_calibration(lens, tmp_path / "lens.yaml")
    procs = [server(tmp_path, "raw", f"weights:={weights}"),
             server(tmp_path, "png", f"weights:={weights}", "image_transport:=compressed",
                    f"camera_info_file:={calib}"),
             server(tmp_path, "lens", f"weights:={weights}", f"camera_info_file:={lens_file}")]
    try:
        node, got = graph.node("lab"), {}
        for name in ("raw", "png", "lens"):
            subscribe(node, got, f"{name}_depth", Image, f"/{name}/depth")
        for name in ("png", "lens"):
            subscribe(node, got, f"{name}_camera_info", CameraInfo, f"/{name}/camera_info", qos_profile_sensor_data)
        subscribe(node, got, "lens_depth_info", CameraInfo, "/lens/depth_info")
        stream_until(graph, procs, node, got, list(got), frame.rgb, frame.camera)
        raw, png, undistorted = (cv.image_to_numpy(got[f"{k}_depth"][0], "32FC1") for k in ("raw", "png", "lens"))
        assert np.isfinite(raw).all() and np.array_equal(raw, png), "PNG is lossless: the same depth to the bit"
        info = got["png_camera_info"][0]          # the calibration file's, stamped like the image
        assert cv.camera_from_info(info) == frame.camera and info.header.stamp.sec == 7
        assert tuple(got["lens_camera_info"][0].d) == lens.d        # the file's calibration, distortion and all
        depth_info = got["lens_depth_info"][0]
        assert not any(depth_info.d) and cv.camera_from_info(depth_info) == lens.undistorted == frame.camera
        assert np.isfinite(undistorted).all() and not np.array_equal(undistorted, raw), "undistorted first"
        log = (tmp_path / "lens.log").read_text()
        assert "undistorting 32x32 images of the plumb_bob calibration" in log, log
    finally:
        stop(*procs)


@pytest.mark.slow
def test_a_session_runs_on_compressed_images_with_a_calibration_file_and_a_crtk_arm(tmp_path):
    """`probemde session --image-transport compressed --camera-info FILE --arm crtk`, the lab's rig simulated: the
    simulated camera sends PNG, the server reads it with the file's calibration (published on /camera/camera_info in
    its place) and the first prediction's metrics are those of the raw image's depth to the last bit; the CRTK arm
    driver probes the targets with the simulated CRTK device (eight times real time) and the loop closes on them."""
    from probemde_core.metrics import depth_metrics
    from probemde_core.model.ensemble import Ensemble, arm_touch_weights
    from probemde_core.sim.scene import make_scene
    from probemde_core.wire.bag import bag_info

    from rosgraph import isolate_domain

    isolate_domain()
    frame = render_frame(make_scene(200000, 0), 128, 128)
    calib = save_calibration(CameraCalibration.from_pinhole(frame.camera), tmp_path / "camera.yaml")
    cmd = [sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", "200000", "--iterations", "1",
           "--per-iteration", "3", "--image-transport", "compressed", "--camera-info", str(calib),
           "--arm", "crtk", "--out", str(tmp_path / "s"), "--timeout", "300",
           "--ros-args", "-p", "sim_crtk_arm:real_time_factor:=8", "-p", "crtk_arm_driver:max_speed_m_s:=0.2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=400,
                          env={**os.environ, "PROBEMDE_NO_PROGRESS": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads((tmp_path / "s" / "session.json").read_text())
    assert doc["config"]["camera"] == {"image_transport": "compressed", "camera_info": str(calib)}
    raw = depth_metrics(Ensemble.load(arm_touch_weights()).predict(frame.rgb, ()).depth, frame.depth)
    assert doc["results"]["probemde"][0]["mean"] == {k: raw[k] for k in doc["results"]["probemde"][0]["mean"]}
    topics = bag_info(tmp_path / "s" / "bag").topics
    assert topics["/camera/image_raw/compressed"].type_name == "sensor_msgs/msg/CompressedImage"
    assert (tmp_path / "s" / "fig4.png").is_file()
    assert doc["config"]["arm"] == "crtk" and (tmp_path / "s" / "logs" / "crtk_arm_driver.log").is_file()
    last = doc["results"]["probemde"][-1]
    arm = arm_statuses(tmp_path / "s" / "bag")[-1]         # the CRTK driver's last status, as recorded
    outcomes = {k[len("status_"):]: int(v) for k, v in arm.items() if k.startswith("status_")}
    assert last["probes"] == 3 and sum(outcomes.values()) == 3, (outcomes, done.stdout[-2000:])
    assert last["measurements"] == int(arm["contacts"]) == outcomes.get("contact", 0), (last, outcomes)


def arm_statuses(bag: Path) -> list[dict]:
    """The values of every arm-driver status in a bag, in order."""
    from probemde_core.wire.bag import read_bag
    from probemde_core.wire.bag.cdr import decode_cdr

    return [{kv.key: kv.value for kv in st.values} for m in read_bag(bag, topics=["/probemde/status"])
            for st in decode_cdr(m.type_name, m.data).status if st.name == "probemde/arm_driver"]
