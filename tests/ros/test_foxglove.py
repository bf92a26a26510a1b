"""The live view over the Foxglove WebSocket protocol, spoken here as Foxglove speaks it (`websockets`, subprotocol
foxglove.sdk.v1): a session with --foxglove advertises its topics, the transforms and the robot description; the
depth channel carries CDR frames that decode to 32FC1 images; late subscribers still get the latched topics. Under
load (bench/live_view_load.py, small): clients come and go without error lines, the (max_clients+1)-th is refused,
memory returns; a flood of bad messages logs one line per interval."""
import asyncio
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import websockets

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile
from std_msgs.msg import String

from probemde_core.wire.bag import decode_cdr
from probemde_core.wire.bag.tf import TF_STATIC_TOPIC, TF_TOPIC
from probemde_core.wire.contract import TOPICS
from probemde_core.wire.messages import image_to_numpy
from probemde_nodes import foxglove_layout
from probemde_nodes.node_util import topic_qos

from rosgraph import Graph, isolate_domain, read_until, start_node, stop

ROOT = Path(__file__).resolve().parents[2]

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
WANTED = ("/probemde/depth", "/camera/image_raw", "/probemde/variance", "/probemde/measurements", "/probemde/markers",
          "/tf", "/tf_static", "/robot_description", "/diagnostics", "/probemde/u_total")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def watch(port: int, topics: tuple[str, ...], timeout_s: float = 60.0) -> tuple[dict, dict[str, bytes]]:
    """Connect, wait for every WANTED channel, subscribe to ``topics``; the advertised channels by topic and the
    first message payload of each subscribed topic."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels: dict[str, dict] = {}
        got: dict[str, bytes] = {}
        subscriptions: dict[int, str] = {}

        async def receive() -> None:
            while True:
                frame = await ws.recv()
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "advertise":
                        channels.update({c["topic"]: c for c in op["channels"]})
                        if not subscriptions and all(t in channels for t in WANTED):
                            subscriptions.update({i + 1: t for i, t in enumerate(topics)})
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": i, "channelId": channels[t]["id"]} for i, t in subscriptions.items()]}))
                elif frame[0] == 0x01:                      # message data: opcode, subscription id, log time, payload
                    sub, _log_time = struct.unpack_from("<IQ", frame, 1)
                    got.setdefault(subscriptions[sub], frame[13:])
                    if len(got) == len(topics):
                        return

        await asyncio.wait_for(receive(), timeout_s)
        return channels, got


@pytest.mark.slow
def test_a_foxglove_client_sees_the_live_session(tmp_path):
    isolate_domain()
    port = free_port()
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", "200001", "--out",
                             str(tmp_path), "--iterations", "1", "--keep-alive", "--foxglove", str(port),
                             "--timeout", "400"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        lines = read_until(proc, lambda lines: bool(lines) and "graph kept alive" in lines[-1])
        assert any(f"ws://localhost:{port}" in line for line in lines), lines
        # joined after the loop: the latched robot description and static transforms come on subscription
        channels, got = asyncio.run(watch(port, ("/probemde/depth", "/robot_description", "/tf_static")))
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err[-3000:]
    assert proc.returncode == 130, err[-3000:]          # Ctrl-C after the loop: 128 + SIGINT, as during it
    depth_channel = channels["/probemde/depth"]
    assert (depth_channel["encoding"], depth_channel["schemaName"], depth_channel["schemaEncoding"]) == \
        ("cdr", "sensor_msgs/msg/Image", "ros2msg")
    assert channels["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage"
    image = decode_cdr("sensor_msgs/msg/Image", got["/probemde/depth"])
    assert image.encoding == "32FC1" and image.header.frame_id == "camera_optical"
    depth = image_to_numpy(image, "32FC1")
    assert depth.ndim == 2 and np.isfinite(depth).all() and 0 < depth.min()
    urdf = decode_cdr("std_msgs/msg/String", got["/robot_description"]).data
    assert "<robot" in urdf and "left_probe_tip" in urdf and "probe_tip" in urdf
    static = decode_cdr("tf2_msgs/msg/TFMessage", got["/tf_static"])
    assert ("endoscope_tip", "camera_optical") in {(t.header.frame_id, t.child_frame_id) for t in static.transforms}


def test_the_shipped_layout_is_current_and_names_only_served_topics(capsys):
    assert foxglove_layout.main(["--check"]) == 0, capsys.readouterr().out
    named: set[str] = set()

    def walk(node) -> None:                # every key or value that is a topic (or a plot path on one)
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, value in items:
            for text in (key, value):
                if isinstance(text, str) and text.startswith("/"):
                    named.add(text.split(".")[0])
            walk(value)

    walk(foxglove_layout.layout())
    served = set(TOPICS.values()) | {TF_TOPIC, TF_STATIC_TOPIC, foxglove_layout.U_TOTAL_TOPIC}
    assert named <= served, named - served
    assert {"/camera/image_raw", "/probemde/depth", "/probemde/variance", "/robot_description",
            "/probemde/measurements", "/probemde/markers", "/probemde/u_total"} <= named


def test_clients_coming_and_going_leave_no_error_and_the_cap_refuses_one_more(tmp_path):
    """bench/live_view_load.py, small: the real view node with a session's streams, 20 idle clients, 3 at a time,
    against max_clients 2."""
    out = tmp_path / "load.json"
    cmd = [sys.executable, "-m", "bench.live_view_load", "--cycles", "20", "--concurrent", "3", "--max-clients", "2",
           "--hold", "0.3", "--rate", "5", "--size", "128x128", "--warmup", "1", "--settle", "2",
           "--log-dir", str(tmp_path), "--json", str(out)]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)   # -m: bench/ from ROOT
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(out.read_text())
    log = (tmp_path / "foxglove_view.log").read_text()
    assert "Callback failed" not in log and figures["error_lines"] == 0, log[-3000:]
    assert figures["cap_refused_extra"] and figures["served_after_cap"], figures
    assert figures["served"] == 20 and figures["view_exit_code"] == 0, figures
    assert "refused live-view client" in log and "(parameter max_clients)" in log
    assert figures["rss_after_mib"] - figures["rss_start_mib"] < 50, figures


def test_a_flood_of_bad_messages_logs_one_line_per_interval_with_a_count(tmp_path):
    isolate_domain()
    flood = 150                         # under the view's reader queue (recording_qos), so none is dropped
    view = start_node("foxglove_view", tmp_path, "port:=0")
    graph = Graph()
    try:
        node = graph.node("flooder")
        latched = topic_qos(TOPICS["robot_description"])       # its durability, but every message kept
        pub = node.create_publisher(String, TOPICS["robot_description"], QoSProfile(
            depth=flood, reliability=latched.reliability, durability=latched.durability))
        bad = [0]                       # bad descriptions the view took: what it forwarded less its own status

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                found = re.search(r"(\d+) messages forwarded", status.message)
                if status.name == "probemde/foxglove_view" and found:
                    bad[0] = int(found.group(1)) - on_diagnostics.seen
                    on_diagnostics.seen += 1

        on_diagnostics.seen = 0

        node.create_subscription(DiagnosticArray, TOPICS["diagnostics"], on_diagnostics, 10)
        assert graph.wait_for(lambda: node.count_subscribers(TOPICS["robot_description"]) > 0, procs=(view,))
        t0 = time.monotonic()
        for k in range(flood):
            pub.publish(String(data=f"<robot {k}"))         # not URDF: the view cannot place the arms
        assert graph.wait_for(lambda: bad[0] >= flood, procs=(view,)), bad
        elapsed_s = time.monotonic() - t0
    finally:
        graph.close()
        stop(view)
    lines = [ln for ln in (tmp_path / "foxglove_view.log").read_text().splitlines() if "cannot show" in ln]
    assert 1 <= len(lines) <= 1 + elapsed_s / 5.0, lines     # one per 5 s interval, not one per message
    assert all("more in" in ln for ln in lines[1:]), lines


def test_a_late_client_gets_the_latest_transforms_of_the_arms(tmp_path):
    """The arms stand still after the loop, so no /tf comes: a Foxglove client that subscribes then still gets the
    latest transform of every moving frame (else the arms' links have none, three tree roots)."""
    import math

    from sensor_msgs.msg import JointState

    from probemde_core.arm.arm_config import load_arm_configs
    from probemde_core.arm.urdf import system_urdf
    from probemde_nodes.node_util import EVENT_QOS, LATCHED_QOS

    isolate_domain()
    port = free_port()
    view = start_node("foxglove_view", tmp_path, f"port:={port}")
    graph = Graph()
    try:
        node = graph.node("late_arm")
        description = node.create_publisher(String, TOPICS["robot_description"], LATCHED_QOS)
        joints = node.create_publisher(JointState, TOPICS["joint_states"], EVENT_QOS)
        assert graph.wait_for(lambda: joints.get_subscription_count() > 0 and description.get_subscription_count()
                              > 0, 60, (view,)), (tmp_path / "foxglove_view.log").read_text()[-2000:]
        description.publish(String(data=system_urdf(load_arm_configs())))

        def latest_rotation() -> float:
            _, got = asyncio.run(watch(port, (TF_TOPIC,), timeout_s=20))
            tf = decode_cdr("tf2_msgs/msg/TFMessage", got[TF_TOPIC])
            by_child = {t.child_frame_id: t for t in tf.transforms}
            assert "left_outer_rotation_link" in by_child, sorted(by_child)       # every moving frame
            return by_child["outer_rotation_link"].transform.rotation.z

        assert latest_rotation() == 0.0        # the description's home pose: the view holds the description
        joints.publish(JointState(name=["outer_rotation"], position=[0.7]))
        deadline = time.monotonic() + 30       # the view may take the joint state after a client came
        while abs(latest_rotation() - math.sin(0.35)) > 1e-6 and time.monotonic() < deadline:
            graph.wait_for(lambda: False, 0.2, (view,))
        assert abs(latest_rotation() - math.sin(0.35)) < 1e-6
    finally:
        graph.close()
        stop(view)
