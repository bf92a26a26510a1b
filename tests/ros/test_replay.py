"""`probemde replay` over real DDS: a plain rclpy subscriber, written as another stack would, receives a bag.

Each test isolates itself with its own ROS_DOMAIN_ID and localhost-only discovery. The replay CLI's input
errors (no DDS) are tested in tests/cli/test_cli_replay.py; a damaged bag (corrupt chunks or summary) and a bag
whose schemas name Python modules here.
"""
import json
import os
import signal
import subprocess
import sys
import time
import zlib

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import SeekingReader
from probemde_core.wire.bag import bag_info
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String

from rclpy_bags import LATCHED, replay_bag, session_bag


def _domain(offset):
    return (os.getpid() + offset) % 100 + 100


@pytest.fixture
def ros_env(monkeypatch, request):
    """Unique domain per test, localhost discovery, for this process and the replay subprocess."""
    domain = _domain(zlib.crc32(request.node.name.encode()) % 50)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("PROBEMDE_NO_PROGRESS", "1")
    return dict(os.environ)


@pytest.fixture
def bag(tmp_path):
    return replay_bag(tmp_path)


class Listener:
    """A plain rclpy node in its own context, as another stack would subscribe."""

    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("replay_listener", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.got = {"/probemde/depth": [], "/probemde/status": [], "/chatter": []}
        self.times = []
        self.node.create_subscription(Image, "/probemde/depth", self._depth, 10)
        self.node.create_subscription(DiagnosticArray, "/probemde/status",
                                      lambda m: self.got["/probemde/status"].append(m), LATCHED)
        self.node.create_subscription(String, "/chatter", lambda m: self.got["/chatter"].append(m), 10)

    def _depth(self, msg):
        self.got["/probemde/depth"].append(msg)
        self.times.append(time.monotonic())

    def spin_until(self, done, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not done():
            self.executor.spin_once(timeout_sec=0.05)
        return done()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _replay(env, *args):
    return subprocess.Popen([sys.executable, "-m", "probemde_nodes.cli", "replay", *map(str, args)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_replay_publishes_bag_with_recorded_timing_and_qos(ros_env, bag, tmp_path):
    path, depth, status = bag
    listener = Listener()
    proc = None
    try:
        proc = _replay(ros_env, path, "--rate", "2", "--topics", "/probemde/depth", "/probemde/status",
                       "--wait-for-subscribers", "15", "--delay", "0.3", "--json", tmp_path / "replay.json")
        assert listener.spin_until(lambda: listener.got["/probemde/depth"], 25), proc.stderr.read() \
            if proc.poll() is not None else "nothing received"
        pubs = {t: listener.node.get_publishers_info_by_topic(t) for t in ("/probemde/depth", "/probemde/status")}
        assert listener.spin_until(lambda: len(listener.got["/probemde/depth"]) == 5
                                   and listener.got["/probemde/status"], 10)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        listener.close()
    assert listener.got["/probemde/depth"] == depth                 # every field as published
    for img in listener.got["/probemde/depth"]:
        assert img.encoding == "32FC1" and img.header.frame_id == "camera_optical"
    assert listener.got["/probemde/status"] == [status]
    assert listener.got["/chatter"] == []                           # not selected
    span = listener.times[-1] - listener.times[0]                   # 4 gaps of 0.2 s at rate 2
    assert 0.25 < span < 0.9, span
    info = bag_info(path)
    (status_pub,) = pubs["/probemde/status"]                        # offered with the recorded QoS
    assert status_pub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert status_pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    (depth_pub,) = pubs["/probemde/depth"]
    assert depth_pub.qos_profile.durability == DurabilityPolicy.VOLATILE
    # the type hash our bag recorded is the one the live graph reports for the type
    assert str(depth_pub.topic_type_hash) == info.topics["/probemde/depth"].type_hash
    assert str(status_pub.topic_type_hash) == info.topics["/probemde/status"].type_hash
    report = json.loads((tmp_path / "replay.json").read_text())
    assert report["published"] == {"/probemde/depth": 5, "/probemde/status": 1}
    assert "replayed 6 messages" in out


def test_replay_loop_stops_cleanly_on_ctrl_c(ros_env, bag):
    path, _, _ = bag
    listener = Listener()
    proc = None
    try:
        proc = _replay(ros_env, path, "--loop", "--rate", "4", "--topics", "/probemde/depth",
                       "--wait-for-subscribers", "15", "--delay", "0")
        assert listener.spin_until(lambda: len(listener.got["/probemde/depth"]) > 6, 25)   # into the 2nd loop
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted" in err and "stopped after" in err



def _flip(path, offset, n=8):
    data = bytearray(path.read_bytes())
    for i in range(offset, offset + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _damage(bag, how):
    """Flip bytes in the middle chunk, in every chunk, or in the summary section of a bag's MCAP file."""
    mcap = bag / f"{bag.name}_0.mcap"
    with open(mcap, "rb") as fh:
        chunks = SeekingReader(fh).get_summary().chunk_indexes
    if how == "summary":
        data = mcap.read_bytes()
        _flip(mcap, int.from_bytes(data[-8 - 20:-8 - 12], "little") + 30, n=64)
        return
    for c in chunks if how == "every chunk" else [chunks[len(chunks) // 2]]:
        _flip(mcap, c.chunk_start_offset + c.chunk_length // 2)


@pytest.mark.parametrize("how", ["one chunk", "summary", "every chunk"])
def test_replay_of_a_damaged_bag_warns_or_fails_in_one_line(ros_env, tmp_path, how):
    """Exit 0 with a 'warning:' line when something is left to publish, else exit 2 with one error line."""
    bag = session_bag(tmp_path / "bag", 4)
    total = bag_info(bag).message_count
    _damage(bag, how)
    proc = _replay(ros_env, bag, "--rate", "50", "--delay", "0", "--json", tmp_path / "r.json")
    out, err = proc.communicate(timeout=60)
    assert "Traceback" not in err, err
    if how == "every chunk":
        lines = [ln for ln in err.splitlines() if "error:" in ln]
        assert proc.returncode == 2 and len(lines) == 1 and "nothing to replay" in lines[0], err
        return
    assert proc.returncode == 0, err
    report = json.loads((tmp_path / "r.json").read_text())
    if how == "one chunk":
        assert "warning: bag damaged: skipped 1 corrupt chunk(s)" in err
        assert 0 < report["message_count"] < total and report["skipped"] == total - report["message_count"]
        assert "skipped in corrupt chunks" in out
    else:
        assert "warning: bag damaged" in err and "fails its CRC check" in err
        assert report["message_count"] == total and report["skipped"] == 0


def test_replay_with_clock_publishes_the_bag_time(ros_env, bag):
    """--clock: the bag's time on /clock (best-effort, as ros2 bag play), rising from the first message's log time
    to about the last one's."""
    from rosgraph_msgs.msg import Clock
    from rclpy.qos import qos_profile_sensor_data

    from rclpy_bags import SPACING_NS, T0

    path, _, _ = bag
    listener = Listener()
    clocks = []
    listener.node.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
                                      qos_profile_sensor_data)
    proc = None
    try:
        proc = _replay(ros_env, path, "--clock", "50", "--topics", "/probemde/depth", "--wait-for-subscribers", "15",
                       "--delay", "0.3")
        assert listener.spin_until(lambda: proc.poll() is not None, 30), "replay did not end"
        listener.spin_until(lambda: False, 0.3)
        assert proc.returncode == 0, proc.stderr.read()
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        listener.close()
    assert len(clocks) >= 10, clocks                              # 0.8 s of bag time at 50 Hz
    assert clocks == sorted(clocks)
    assert T0 <= clocks[0] and clocks[-1] <= T0 + 1000 + 4 * SPACING_NS + 10**8


def test_replay_publishes_the_allowed_topics_of_a_bag_naming_modules_and_imports_nothing(ros_env, tmp_path):
    """A bag is data: a channel whose schema names a Python module is skipped with a warning line naming it, and
    the module - importable here, on PYTHONPATH - is never imported; the other topics are replayed."""
    from helpers import CRAFTED_TYPES, crafted_bag, marker_package

    marker = marker_package(tmp_path / "site")
    crafted = {"/thing": CRAFTED_TYPES[0], "/idle": CRAFTED_TYPES[1]}
    bag = crafted_bag(tmp_path / "crafted.mcap", crafted)
    env = {**ros_env, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), ros_env.get("PYTHONPATH", "")])}
    listener = Listener()
    proc = None
    try:
        proc = _replay(env, bag, "--wait-for-subscribers", "15", "--delay", "0.3", "--rate", "5")
        assert listener.spin_until(lambda: len(listener.got["/chatter"]) == 3 and proc.poll() is not None, 30)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert [m.data for m in listener.got["/chatter"]] == [f"message {k}" for k in range(3)]
    warnings = [ln for ln in err.splitlines() if "warning: skipped topic" in ln]
    assert len(warnings) == 2 and all(f"'{t}'" in w and f"'{crafted[t]}'" in w
                                      for t, w in zip(sorted(crafted), warnings)), err
    assert "replayed 3 messages on 1 topics" in out
    assert not marker.exists(), marker.read_text()
