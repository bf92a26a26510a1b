"""The live view over the Foxglove WebSocket protocol, spoken here as Foxglove speaks it (`websockets`, subprotocol
foxglove.sdk.v1): a session with --foxglove advertises its topics, the transforms and the robot description; the
depth channel carries CDR frames that decode to 32FC1 images; late subscribers still get the latched topics."""
import asyncio
import json
import os
import signal
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest
import websockets

from probemde_core.bag import decode_cdr
from probemde_core.bag.tf import TF_STATIC_TOPIC, TF_TOPIC
from probemde_core.contract import TOPICS
from probemde_core.messages import image_to_numpy
from probemde_nodes import foxglove_layout

from rosgraph import isolate_domain, read_until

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
