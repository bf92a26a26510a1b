"""engine.map_tasks on a real two-node Ray cluster on loopback: a node removed mid-run, with the worker it held,
loses and repeats nothing."""
import sys
import time

import pytest

from probemde_core.engine import map_tasks

ray = pytest.importorskip("ray")
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def slow_square(x: int) -> int:
    time.sleep(0.3)
    return x * x


def test_a_node_removed_mid_run_loses_and_repeats_nothing():
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.1"})
    second = cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
    ray.init(address=cluster.address, logging_level="ERROR")
    try:
        cluster.wait_for_nodes()
        assert len(ray.nodes()) == 2 and {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
        seen, removed = [], []

        def after(i, r):
            seen.append(i)
            if len(seen) == 2 and not removed:          # mid-run: the second node goes with its worker
                cluster.remove_node(second)
                removed.append(True)

        out = map_tasks(slow_square, list(range(10)), engine="ray", workers=2, on_result=after)
        assert removed and out == [i * i for i in range(10)]
        assert sorted(seen) == list(range(10))
        assert sum(n["Alive"] for n in ray.nodes()) == 1
    finally:
        ray.shutdown()
        cluster.shutdown()
