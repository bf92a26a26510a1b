"""Fuzzing the live graph (issue 13): malformed instances of every message type each node subscribes to, generated
from the graph's own traffic (tests/ros/fuzzing.py), published at every node; all nodes must stay alive and
/probemde/depth must keep flowing."""
import os
import signal
import subprocess
import sys

import pytest
from sensor_msgs.msg import Image

from probemde_core.contract import NODES, TOPIC_QOS, TOPICS
from probemde_nodes.node_util import topic_qos

from fuzzing import message_class, sample_mutants
from rosgraph import SESSION_PROCESSES, Graph, isolate_domain, node_processes, read_until

#: mutants published per subscribed topic
PER_TOPIC = 120


def subscribed_topics(node) -> dict[str, str]:
    """topic -> type of everything the graph's nodes subscribe to (asked of the live graph, not listed here)."""
    out: dict[str, str] = {}
    for name in NODES:
        for topic, types in node.get_subscriber_names_and_types_by_node(name, "/"):
            if topic in TOPIC_QOS:                    # the graph's own topics (not /rosout, parameter events)
                out[topic] = types[0]
    return out


@pytest.mark.slow
def test_malformed_messages_at_every_node_kill_nothing_and_depth_keeps_flowing(tmp_path):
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
        sent = 0
        for topic in topics:
            for i, bad in enumerate(sample_mutants(samples[topic], PER_TOPIC, seed=hash(topic) % 1000)):
                pubs[topic].publish(bad)
                sent += 1
                if i % 10 == 0:
                    graph.executor.spin_once(timeout_sec=0.01)
        assert sent > 300, sent
        before = len(depth)
        # still flowing after the fuzzing, every node alive, the session still running
        assert graph.wait_for(lambda: len(depth) >= before + 3, 120), "depth stopped flowing after malformed input"
        assert all(os.path.exists(f"/proc/{p}") for p in pids) and proc.poll() is None, proc.stderr.read()
        assert sorted(node_processes(proc.pid)) == sorted(pids)
    finally:
        graph.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    for log in (tmp_path / "logs").glob("*.log") if (tmp_path / "logs").is_dir() else []:
        assert "Traceback" not in log.read_text(), log
