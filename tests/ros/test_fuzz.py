"""Fuzzing the live graph (issue 13): malformed instances of every message type each node subscribes to, generated
from the graph's own traffic (tests/ros/fuzzing.py), published at every node; all nodes must stay alive and
/probemde/depth must keep flowing. Every number of the scene description and of every node's status is also set
to NaN, +-inf, negative and beyond-int64 values (issue 36): each is refused with a warning naming it.

The draws are reproducible: the base seed is printed, and PROBEMDE_FUZZ_SEED=<seed> replays a run."""
import json
import math
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import String

from probemde_core.wire.contract import (NODES, TOPIC_QOS, TOPICS, ArmStatus, PlannerStatus, ScenePublisherStatus,
                                     ServerStatus)
from probemde_nodes.conversions import status_message
from probemde_nodes.node_util import STATUS_READER_QOS, topic_qos

from fuzzing import (FUZZ_SEED_ENV, HOSTILE_NUMBER_STRINGS, HOSTILE_NUMBERS, base_seed, message_class, sample_mutants,
                     topic_seed, value_mutants)
from rosgraph import SESSION_PROCESSES, Graph, isolate_domain, node_processes, read_until

#: mutants published per subscribed topic
PER_TOPIC = 120
#: one status of every node, with plausible values: the bases of the status value mutants
STATUSES = (ScenePublisherStatus(seed=200001, view=0, width=64, height=64),
            ServerStatus(image_stamp_ns=5, measurements=3, measurements_stamp_ns=4, u_total=1e-6, predict_ms=12.0,
                         computed=True, touch_residual_median=0.03, touch_residual_max=0.2, u_ratio=0.4),
            PlannerStatus(phase="done", strategy="random", iteration=1, planner_ms_total=3.0, budget=5, probes=5,
                          measurements=5, prediction_stamp_ns=5, u_total=1e-6, grid_points=9, reason="budget"),
            ArmStatus(phase="idle", probes=5, contacts=4, simulated_s=2.5, compute_s=0.5,
                      outcomes={"contact": 4, "unreachable": 1}))


def subscribed_topics(node) -> dict[str, str]:
    """topic -> type of everything the graph's nodes subscribe to (asked of the live graph, not listed here)."""
    out: dict[str, str] = {}
    for name in NODES:
        for topic, types in node.get_subscriber_names_and_types_by_node(name, "/"):
            if topic in TOPIC_QOS:                    # the graph's own topics (not /rosout, parameter events)
                out[topic] = types[0]
    return out


def status_with(record, **wire: str) -> DiagnosticArray:
    """The status message of ``record`` with some of its published values replaced by the strings ``wire``."""
    msg = status_message(rclpy.clock.Clock().now().to_msg(), record)
    for kv in msg.status[0].values:
        kv.value = wire.get(kv.key, kv.value)
    return msg


def logs_contain(log_dir: Path, *needles: str) -> bool:
    """Whether the node logs of a session hold every needle."""
    text = "".join(p.read_text(errors="replace") for p in log_dir.glob("*.log")) if log_dir.is_dir() else ""
    return all(n in text for n in needles)


def test_topic_seeds_are_crc32_of_the_topic_mixed_with_the_base():
    assert topic_seed("123456789", 0) == 0xCBF43926            # CRC-32's published check value
    assert topic_seed("", 0) == 0
    assert topic_seed(TOPICS["depth"], 0) == 3029426365         # pinned: a failure's seed replays in any process
    assert topic_seed(TOPICS["depth"], 7) == 3029426365 ^ 7
    assert topic_seed(TOPICS["measurements"], 0) == 4073988389
    assert len({topic_seed(t, 0) for t in TOPICS.values()}) == len(set(TOPICS.values())), "one stream per topic"


def test_the_base_seed_comes_from_the_environment(monkeypatch):
    monkeypatch.delenv(FUZZ_SEED_ENV, raising=False)
    assert base_seed() == 0
    monkeypatch.setenv(FUZZ_SEED_ENV, "1234")
    assert base_seed() == 1234


_DRAW = """
import json, sys
sys.path.insert(0, {here!r})
from std_msgs.msg import String
from fuzzing import sample_mutants, topic_seed
msg = String(data=json.dumps({{"seed": 200001, "view": 0, "kind": "airway", "radius_m": 0.01}}))
print(json.dumps([topic_seed("/sim/scene_description", 5)] + [m.data for m in sample_mutants(msg, 6, seed=topic_seed(
    "/sim/scene_description", 5))]))
"""


def test_the_draws_are_the_same_in_processes_with_different_hash_seeds():
    """What a failure's seed names is what another process draws: Python's own hash() would differ here."""
    code = _DRAW.format(here=str(Path(__file__).resolve().parent))
    draws = []
    for hash_seed in ("1", "2", "random"):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONHASHSEED": hash_seed})
        assert r.returncode == 0, r.stderr
        draws.append(json.loads(r.stdout))
    assert draws[0] == draws[1] == draws[2]
    assert draws[0][0] == zlib.crc32(b"/sim/scene_description") ^ 5 and len(draws[0]) == 7
    assert len(set(draws[0][1:])) == 6, "six different mutants"


@pytest.mark.slow
def test_malformed_messages_at_every_node_kill_nothing_and_depth_keeps_flowing(tmp_path):
    base = base_seed()
    print(f"fuzz base seed {base} (replay: {FUZZ_SEED_ENV}={base})")
    isolate_domain()
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", "200001", "--out",
                             str(tmp_path), "--iterations", "1", "--keep-alive", "--timeout", "400"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    graph = Graph()
    try:
        node = graph.node("fuzzer")
        depth = []
        node.create_subscription(Image, TOPICS["depth"], depth.append, topic_qos(TOPICS["depth"]))
        read_until(proc, lambda lines: bool(lines) and "graph kept alive" in lines[-1])   # the loop is done
        assert graph.wait_for(lambda: len(node_processes(proc.pid)) == SESSION_PROCESSES and depth, 120), \
            "no depth within 120 s"
        topics: dict[str, str] = {}
        assert graph.wait_for(lambda: topics.update(subscribed_topics(node)) or len(topics) >= 6, 60), topics
        # one real message of each subscribed topic, as the base the mutants are made from
        samples: dict[str, object] = {}
        for topic, type_name in topics.items():
            node.create_subscription(message_class(type_name), topic,
                                     lambda m, t=topic: samples.setdefault(t, m), topic_qos(topic))
        graph.wait_for(lambda: len(samples) == len(topics), 30)   # some topics may carry nothing now
        for topic, type_name in topics.items():          # a topic with no traffic yet: a default instance
            samples.setdefault(topic, message_class(type_name)())
        pubs = {t: node.create_publisher(message_class(topics[t]), t, topic_qos(t)) for t in topics}
        assert graph.wait_for(lambda: all(node.count_subscribers(t) > 0 for t in topics), 60), topics
        pids = node_processes(proc.pid)
        seeds = {t: topic_seed(t, base) for t in topics}
        replay = f"fuzz seed {base}: {FUZZ_SEED_ENV}={base} replays it; topic seeds {seeds}"
        print(replay)
        sent = 0
        for topic in topics:
            for i, bad in enumerate(sample_mutants(samples[topic], PER_TOPIC, seed=seeds[topic])):
                pubs[topic].publish(bad)
                sent += 1
                if i % 10 == 0:
                    graph.executor.spin_once(timeout_sec=0.01)
        assert sent > 300, sent
        # every number of the scene description and of every node's status, set to each hostile number
        bases = {TOPICS["scene"]: [samples[TOPICS["scene"]]],
                 TOPICS["status"]: [status_message(rclpy.clock.Clock().now().to_msg(), r) for r in STATUSES]}
        # statuses through a deep writer queue, paced: the latched writer keeps one sample, so a burst would reach
        # the readers as its last message alone
        value_pubs = {TOPICS["scene"]: pubs[TOPICS["scene"]],
                      TOPICS["status"]: node.create_publisher(DiagnosticArray, TOPICS["status"], STATUS_READER_QOS)}
        valued = {}
        for topic, msgs in bases.items():
            assert topic in pubs, (topic, sorted(pubs))
            for msg in msgs:
                for bad in value_mutants(msg):
                    value_pubs[topic].publish(bad)
                    valued[topic] = valued.get(topic, 0) + 1
                    graph.executor.spin_once(timeout_sec=0.002)
        # at least every field once with every hostile number (lists and the pose have more numbers than one)
        scene_fields = len(json.loads(samples[TOPICS["scene"]].data))
        status_values = sum(len(r.values()) for r in STATUSES)
        assert valued[TOPICS["scene"]] >= scene_fields * len(HOSTILE_NUMBERS), valued
        assert valued[TOPICS["status"]] == status_values * len(HOSTILE_NUMBER_STRINGS), valued
        # each is refused with a warning that names it (the arm driver's for scenes, the planner's for statuses);
        # warnings are throttled per cause, so one of each is sent again until its line appears
        scene = json.loads(samples[TOPICS["scene"]].data)
        probes = ((pubs[TOPICS["scene"]], String(data=json.dumps({**scene, "seed": 10**30}))),
                  (value_pubs[TOPICS["status"]], status_with(STATUSES[3], simulated_s="nan")))
        needles = ("ignoring scene description: scene field 'seed' = 1000000000000000000000000000000 is not an",
                   "ignoring status: status probemde/arm_driver: value 'simulated_s' = nan is not a finite number")
        last = [0.0]

        def warned() -> bool:
            if time.monotonic() - last[0] > 0.5:
                last[0] = time.monotonic()
                for pub, msg in probes:
                    pub.publish(msg)
            return logs_contain(tmp_path / "logs", *needles)

        assert graph.wait_for(warned, 60), f"no warning naming the refused values ({replay})"
        before = len(depth)
        # still flowing after the fuzzing, every node alive, the session still running
        assert graph.wait_for(lambda: len(depth) >= before + 3, 120), \
            f"depth stopped flowing after malformed input ({replay})"
        assert all(os.path.exists(f"/proc/{p}") for p in pids) and proc.poll() is None, \
            f"a node died ({replay}): {proc.stderr.read()}"
        assert sorted(node_processes(proc.pid)) == sorted(pids), replay
    finally:
        graph.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    for log in (tmp_path / "logs").glob("*.log") if (tmp_path / "logs").is_dir() else []:
        assert "Traceback" not in log.read_text(), log


def test_the_session_monitor_keeps_out_of_range_statuses_out_of_its_record():
    """What session.json reports of the arm, planner and server comes from the monitor's record: an injected status
    with simulated_s=-1 (issue 36), NaN or a count beyond int64 is dropped; a valid one after it is taken."""
    from probemde_nodes.session_runner import SessionMonitor

    isolate_domain()
    rclpy.init()
    try:
        monitor = SessionMonitor(lambda snap: None)
        injector = Node("status_injector")
        pub = injector.create_publisher(DiagnosticArray, TOPICS["status"], topic_qos(TOPICS["status"]))
        executor = rclpy.executors.SingleThreadedExecutor()
        for n in (monitor, injector):
            executor.add_node(n)

        def spin_until(condition, timeout_s: float = 30.0) -> bool:
            deadline = time.monotonic() + timeout_s
            while not condition() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return condition()

        def send(record, **wire) -> None:
            pub.publish(status_with(record, **wire))

        assert spin_until(lambda: pub.get_subscription_count() > 0), "the monitor never subscribed"
        arm, planner, server = STATUSES[3], STATUSES[2], STATUSES[1]
        for bad in ("-1", "nan", "inf", "-inf", "1e400"):
            send(arm, simulated_s=bad)
            send(arm, compute_s=bad)
            send(planner, planner_ms_total=bad)
            send(server, predict_ms=bad)
        send(arm, probes=str(2**63), contacts="99999999999999999999")
        send(STATUSES[0])                                   # a marker: everything before it was handled
        assert spin_until(lambda: monitor.assembler.seed == 200001), "the marker status never arrived"
        assert monitor.arm is None and monitor.compute == {"ensemble_ms": 0.0, "planner_ms": 0.0,
                                                           "arm_compute_s": 0.0, "arm_simulated_s": 0.0}
        send(arm)
        assert spin_until(lambda: monitor.arm is not None), "a valid arm status was not taken"
        assert monitor.arm == arm and monitor.compute["arm_simulated_s"] == 2.5
        assert all(math.isfinite(v) and v >= 0 for v in monitor.compute.values())
        executor.shutdown()
        monitor.destroy_node()
        injector.destroy_node()
    finally:
        rclpy.try_shutdown()
