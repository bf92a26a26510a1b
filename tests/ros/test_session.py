"""`probemde session` end to end over real DDS: the loop improves depth, the bag holds the robot in 3D as rosbag2
would record it, and a dying node or Ctrl-C stops the session cleanly with a complete bag (an external arm driver:
tests/ros/test_examples.py)."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from probemde_core.wire.bag.qos import qos_from_yaml

from helpers import assert_figure
from rosgraph import SESSION_PROCESSES, isolate_domain, node_processes, process_running, read_until

SEED = "200001"


def session(out: Path, *extra: str, **popen) -> subprocess.Popen:
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    cmd = [sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", SEED, "--out", str(out),
           "--timeout", "400", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **popen)


def read_bag(bag: Path) -> dict[str, int]:
    """Message count per topic, read completely with the mcap library (summary and every record)."""
    files = sorted(bag.glob("*.mcap"))
    assert files, f"no .mcap in {bag}"
    counts: dict[str, int] = {}
    with open(files[0], "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None, "bag was not finalised"
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.fixture(autouse=True)
def domain():
    isolate_domain()


@pytest.mark.slow
def test_session_runs_five_iterations_and_beats_zero_probes(tmp_path):
    proc = session(tmp_path, "--precision", "portable")            # what make demo runs
    out, err = proc.communicate(timeout=500)
    assert proc.returncode == 0, err[-3000:]
    rows = [ln for ln in out.splitlines() if ln.startswith("|") and ln.split("|")[1].strip().isdigit()]
    assert [int(r.split("|")[1]) for r in rows] == [0, 5, 10, 15, 20, 25], out
    doc = json.loads((tmp_path / "session.json").read_text())
    entries = doc["results"]["probemde"]
    assert [e["probes"] for e in entries] == [0, 5, 10, 15, 20, 25]
    first, last = entries[0]["mean"], entries[-1]["mean"]
    assert last["abs_rel"] < first["abs_rel"] and last["rmse"] < first["rmse"], (first, last)
    # the live session is the benchmark's row for its scene, every metric to the last bit: the camera renders at the
    # ensemble's grid, the planner and the arm driver draw the benchmark's random streams (scene_seed), and the
    # benchmark's arms take targets and give contacts at the topics' float32, in the targets' order (with exact
    # pixels and float64 contacts this scene's row parted from the session's at 20 probes)
    # portable in both: the nodes' processes ran with the kernels pinned (a bf16 or unpinned server parts from
    # this row within the first iterations)
    assert doc["config"]["camera_size"] == [128, 128] and doc["config"]["precision"] == "portable"
    bench_json = tmp_path / "benchmark.json"
    seeds = f"{SEED}:{int(SEED) + 1}"
    done = subprocess.run([sys.executable, "-m", "probemde_nodes.cli", "benchmark", "--seeds", seeds, "--probe", "arm",
                           "--strategies", "probemde", "--precision", "portable", "--json", str(bench_json)],
                          capture_output=True, text=True, env={**os.environ, "PROBEMDE_NO_PROGRESS": "1"}, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    bench = json.loads(bench_json.read_text())
    row = [(e["probes"], e["mean"]) for e in bench["results"]["probemde"]]
    assert row == [(e["probes"], e["mean"]) for e in entries], (row, entries)
    contacts = [e["measurements"] for e in entries]
    assert bench["contacts"]["probemde"] == contacts, (bench["contacts"], contacts)
    # the contacts only accumulate, and the arms touch some of the targets (none re-planned; the others stop for
    # safety or are unreachable): on this scene 15 of the 25 with the 128x128 standard_noise ensemble and camera
    # (AbsRel 0.171 -> 0.088; 4 while the camera streamed 64x64 and the prediction was 27 % off; other kernels,
    # e.g. bf16, pick other targets)
    assert contacts[0] == 0 and all(b >= a for a, b in zip(contacts, contacts[1:])) and contacts[-1] >= 2, contacts
    assert [int(r.split("|")[2]) for r in rows] == contacts, out      # the printed table's contacts column
    counts = read_bag(Path(doc["bag"]))
    for topic in ("/camera/image_raw", "/sim/depth_ground_truth", "/probemde/depth", "/probemde/variance",
                  "/probemde/uncertainty_gradient", "/probemde/probe_targets", "/probemde/measurements",
                  "/arm/joint_states", "/arm/capacitance", "/probemde/status", "/probemde/markers"):
        assert counts.get(topic, 0) > 0, f"{topic} missing from the bag: {counts}"
    assert counts["/probemde/probe_targets"] == 5
    assert_figure(tmp_path / "fig4.png", (1365, 858), (2, 3), min_ink=0.4, min_colour=0.15)      # six image panels
    # the robot in 3D: its URDF, static and moving transforms (written by the recorder), decoded by rosbags
    with RosbagsReader(Path(doc["bag"])) as bag:
        store = get_typestore(Stores.ROS2_JAZZY)
        frames = {}
        for conn, _, raw in bag.messages([c for c in bag.connections if c.topic in ("/tf", "/tf_static")]):
            for t in store.deserialize_cdr(raw, conn.msgtype).transforms:
                frames.setdefault(conn.topic, set()).add((t.header.frame_id, t.child_frame_id))
        urdf = [store.deserialize_cdr(raw, c.msgtype).data
                for c, _, raw in bag.messages([c for c in bag.connections if c.topic == "/robot_description"])]
        levels = {st.name: st.level for c, _, raw in bag.messages([c for c in bag.connections
                                                                  if c.topic == "/diagnostics"])
                  for st in store.deserialize_cdr(raw, c.msgtype).status}
    # as rosbag2 records: publish time = the publisher's source timestamp (before receipt), offered QoS = the
    # publishers' (the server's transient-local depth, the camera's reliable stream: not the recorder's reader QoS)
    with open(sorted(Path(doc["bag"]).glob("*.mcap"))[0], "rb") as fh:
        reader = make_reader(fh)
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        lags = [m.log_time - m.publish_time for _, c, m in reader.iter_messages(topics=["/probemde/depth"])]
    assert lags and min(lags) >= 0 and max(lags) > 0, lags[:5]
    offered = {t: qos_from_yaml(channels[t].metadata["offered_qos_profiles"]) for t in ("/probemde/depth",
                                                                                        "/camera/image_raw")}
    assert [q.durability for q in offered["/probemde/depth"]] == ["transient_local"], offered
    assert [q.reliability for q in offered["/camera/image_raw"]] == ["reliable"], offered
    assert ("camera_optical", "arm_base") in frames["/tf_static"]
    assert ("channel_exit", "outer_rotation_link") in frames["/tf"]
    assert ("left_channel_exit", "left_outer_rotation_link") in frames["/tf"]
    assert urdf and "<robot" in urdf[0]
    assert set(levels) == {f"probemde/{n}" for n in ("session_recorder", "scene_publisher", "mde_server",
                                                       "probe_planner", "arm_driver")}, levels


def _is_row(line: str) -> bool:
    return line.startswith("|") and line.split("|")[1].strip().isdigit()


def wait_for_rows(proc: subprocess.Popen, n: int, timeout: float = 300) -> list[str]:
    """Read the session's stdout until ``n`` metric rows were printed."""
    lines = read_until(proc, lambda ls: sum(map(_is_row, ls)) >= n, timeout)
    return [ln for ln in lines if _is_row(ln)]


def child_pid(parent: int, module: str) -> int:
    out = subprocess.run(["pgrep", "-P", str(parent), "-f", module], capture_output=True, text=True).stdout.split()
    assert out, f"no child process {module}"
    return int(out[0])


@pytest.mark.slow
def test_a_killed_node_stops_the_session_cleanly_with_a_readable_bag(tmp_path):
    proc = session(tmp_path)
    wait_for_rows(proc, 1)
    os.kill(child_pid(proc.pid, "probemde_nodes.container"), signal.SIGKILL)   # the server and its peers
    out, err = proc.communicate(timeout=120)
    assert proc.returncode not in (0, None)
    assert "Traceback" not in err, err
    assert "mde_server" in err and "exited" in err, err
    assert read_bag(tmp_path / "bag").get("/probemde/depth", 0) >= 1


@pytest.mark.slow
def test_ctrl_c_finalises_the_bag(tmp_path):
    proc = session(tmp_path)
    wait_for_rows(proc, 2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert "interrupted" in err
    assert read_bag(tmp_path / "bag").get("/probemde/depth", 0) >= 2


def alive(pid: int) -> bool:
    """Running (a zombie, dead but not yet reaped by whoever adopted it, counts as gone)."""
    return process_running(pid)


def wait_until(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


def running_session(out: Path, rows: int) -> tuple[subprocess.Popen, list[int]]:
    """A session that printed ``rows`` metric rows, and the pids of its node processes."""
    proc = session(out)
    wait_for_rows(proc, rows)
    children = node_processes(proc.pid)
    assert len(children) == SESSION_PROCESSES, children
    return proc, children


@pytest.mark.slow
def test_sigterm_stops_the_graph_like_ctrl_c_and_keeps_the_results_so_far(tmp_path):
    proc, children = running_session(tmp_path, 2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err                     # 128 + SIGTERM, as a shell reports it
    assert "Traceback" not in err and "interrupted by SIGTERM" in err, err
    doc = json.loads((tmp_path / "session.json").read_text())
    assert doc["config"]["stopped_by"] == "SIGTERM" and len(doc["results"]["probemde"]) >= 2
    assert read_bag(tmp_path / "bag").get("/probemde/depth", 0) >= 2
    assert not [p for p in children if alive(p)], "every node stopped with the session"
    with RosbagsReader(tmp_path / "bag") as bag:            # an independent reader opens it, metadata.yaml and all
        assert bag.message_count > 0 and "/probemde/depth" in {c.topic for c in bag.connections}


@pytest.mark.slow
def test_sigterm_under_keep_alive_exits_128_plus_the_signal(tmp_path):
    proc = session(tmp_path, "--iterations", "0", "--keep-alive")
    read_until(proc, lambda lines: bool(lines) and "graph kept alive" in lines[-1])   # the loop is done
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err                     # once 0: the signal's end was taken as success
    assert "Traceback" not in err, err
    doc = json.loads((tmp_path / "session.json").read_text())   # the results were complete: they are kept
    assert doc["config"]["timing"]["kept_alive_until"] == "SIGTERM" and doc["results"]["probemde"], doc["config"]
    assert read_bag(tmp_path / "bag").get("/probemde/depth", 0) >= 1


@pytest.mark.slow
def test_nodes_stop_and_the_bag_is_finalised_when_the_session_is_killed(tmp_path):
    proc, children = running_session(tmp_path, 1)
    proc.kill()                                            # SIGKILL: the session cannot stop anything itself
    proc.communicate(timeout=60)
    assert wait_until(lambda: not [p for p in children if alive(p)], 60), "nodes outlived a killed session"
    # the parent-death SIGINT stops each node through rclpy alone: a KeyboardInterrupt that Python raised wherever
    # it was next once cut the shutdown short (the bag left unfinished), once printed a traceback from inside
    # sys.unraisablehook (node_util._spin_and_destroy; tests/ros/test_node_util.py)
    log = (tmp_path / "logs" / "session_recorder.log").read_text()
    assert "Traceback" not in log and "fatal" not in log and "bag closed" in log, log
    assert read_bag(tmp_path / "bag").get("/probemde/depth", 0) >= 1   # the recorder finalised it on its way out
    with RosbagsReader(tmp_path / "bag") as bag:
        assert bag.message_count > 0


@pytest.mark.slow
def test_a_node_dying_under_keep_alive_is_reported_with_a_non_zero_exit(tmp_path):
    proc = session(tmp_path, "--iterations", "1", "--keep-alive", "--isolate")   # every node a process of its own
    read_until(proc, lambda lines: bool(lines) and "graph kept alive" in lines[-1])   # the loop is done
    os.kill(child_pid(proc.pid, "probemde_nodes.nodes.scene_publisher"), signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err                   # once exit 0 with no message (issue 13)
    assert "Traceback" not in err and "scene_publisher" in err and "while the graph was kept alive" in err, err
    doc = json.loads((tmp_path / "session.json").read_text())   # the results were complete: they are kept
    assert [e["probes"] for e in doc["results"]["probemde"]] == [0, 5]


def test_the_recorder_starts_before_the_composed_nodes_and_isolated_nodes_start_in_waves():
    from probemde_nodes.session_runner import start_order

    wanted = ["session_recorder", "scene_publisher", "mde_server", "probe_planner", "arm_driver", "foxglove_view"]
    assert start_order(wanted, isolate=False) == [
        (["session_recorder", "foxglove_view"], False),
        (["probe_planner", "arm_driver", "mde_server", "scene_publisher"], True)]   # readers built first
    assert start_order(wanted, isolate=True) == [
        (["session_recorder", "probe_planner", "arm_driver", "foxglove_view"], False), (["mde_server"], False),
        (["scene_publisher"], False)]
    # an external camera and arm: no empty wave, the server still composed with the planner
    assert start_order(["session_recorder", "mde_server", "probe_planner"], isolate=False) == [
        (["session_recorder"], False), (["probe_planner", "mde_server"], True)]
