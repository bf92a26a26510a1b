"""examples/ run as a lab would run them, against a real session: a best-effort camera publisher feeds a session
without the simulated camera and another stack's depth consumer gets depth back; a bring-your-own arm driver
replaces the simulated arm and the loop still improves depth."""
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from probemde_core.model.ensemble import arm_touch_weights, ensemble_resolution
from probemde_core.sim.scene import render_frame
from probemde_core.sim.airway import AirwayScene

from rosgraph import isolate_domain

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def run(args: list, log: Path | None = None) -> subprocess.Popen:
    """A Python process; its output piped, or into ``log``."""
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1", "PYTHONUNBUFFERED": "1"}
    out = open(log, "w") if log else subprocess.PIPE
    return subprocess.Popen([sys.executable, *map(str, args)], stdout=out,
                            stderr=subprocess.STDOUT if log else subprocess.PIPE, text=True, env=env)


def session(out: Path, *extra: str) -> subprocess.Popen:
    return run(["-m", "probemde_nodes.cli", "session", "--seed", "200001", "--out", out, "--timeout", "400", *extra])


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()


@pytest.fixture(autouse=True)
def domain():
    isolate_domain()


@pytest.mark.slow
def test_own_camera_best_effort_gets_depth_to_another_stack(tmp_path):
    frame = render_frame(AirwayScene.from_seed(200001), 64, 64)
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    graph = session(tmp_path / "s", "--no-sim-camera", "--iterations", "0", "--keep-alive")
    camera = consumer = None
    try:
        camera = run([EXAMPLES / "camera_publisher.py", image, "--rate-hz", "5"])
        consumer = run([EXAMPLES / "depth_consumer.py", "--count", "2"])
        out, err = consumer.communicate(timeout=300)
        assert consumer.returncode == 0, err[-2000:]
        w, h = ensemble_resolution(arm_touch_weights())            # depth at the model's size (output_resolution)
        lines = [ln for ln in out.splitlines() if ln.startswith(f"depth {w}x{h}")]
        assert len(lines) == 2 and all("frame camera_optical" in ln and " mm" in ln for ln in lines), out
        assert graph.poll() is None and camera.poll() is None
    finally:
        stop(*(p for p in (consumer, camera, graph) if p is not None))


@pytest.mark.slow
def test_own_arm_driver_closes_the_loop(tmp_path):
    arm = run([EXAMPLES / "arm_driver.py"], log=tmp_path / "arm.log")
    proc = session(tmp_path / "s", "--no-sim-arm", "--iterations", "2")
    try:
        out, err = proc.communicate(timeout=400)
        assert proc.returncode == 0, err[-3000:]
        entries = json.loads((tmp_path / "s" / "session.json").read_text())["results"]["probemde"]
        assert [e["measurements"] for e in entries] == [0, 5, 10]
        assert entries[-1]["mean"]["abs_rel"] < entries[0]["mean"]["abs_rel"]
    finally:
        stop(proc, arm)
    log = (tmp_path / "arm.log").read_text()
    assert "answered 5 targets, 10 contacts so far" in log and "Traceback" not in log, log[-2000:]


def example(name: str):
    """The module of examples/<name>.py, imported as another stack's code would be run."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_best_effort_camera_is_heard_by_the_session_monitor_and_the_example_arm_driver():
    """examples/camera_publisher.py publishes sensor-data QoS (best-effort): the session's monitor (its image for
    the snapshots, --no-sim-camera) and examples/arm_driver.py (camera info) must match it."""
    from probemde_nodes.session_runner import SessionMonitor

    rclpy.init()
    nodes, executor = [], SingleThreadedExecutor()
    try:
        nodes.append(example("camera_publisher").CameraPublisher(np.full((16, 16, 3), 90, np.uint8), 90.0, 20.0))
        arm = example("arm_driver").MyArmDriver()
        monitor = SessionMonitor(lambda snapshot: None, expect_ground_truth=False)
        nodes += [arm, monitor]
        images = []
        monitor.on_image = lambda kind, encoding, msg: images.append(kind)
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 30
        while not ("rgb" in images and arm.k is not None) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert "rgb" in images, "the monitor got no image from a best-effort camera"
        assert arm.k is not None, "examples/arm_driver.py got no camera info from a best-effort camera"
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
