"""How quickly the arm driver answers what must not wait behind a batch, over real DDS.

    python -m bench.arm_driver_latency

Starts the real arm driver (both arms, scene 200004 at 32x32, max_targets_per_batch 40) as the fail-safe test
does (tests/ros/test_arm_failsafe.py's Driver) and prints: the time to refuse and answer a 300-target batch, the
latency of list_parameters while a 40-target batch probes, and the time from /probemde/stop to the answer.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m bench.arm_driver_latency", description=__doc__.split("\n")[0],
                            epilog="Needs rclpy and the ROS test helpers (tests/ros).").parse_args(argv)
    sys.path[:0] = [str(ROOT / "tests" / "ros"), str(ROOT / "tests")]   # the fail-safe test's Driver and rosgraph
    from rcl_interfaces.srv import ListParameters
    from std_msgs.msg import String

    import test_arm_failsafe as failsafe
    from rosgraph import Graph, isolate_domain, stop

    isolate_domain()
    graph = Graph()
    driver = failsafe.Driver(graph, Path(tempfile.mkdtemp()))
    try:
        t0 = time.monotonic()
        driver.plan(driver.reachable(300), driver.truth, 100, 101)
        driver.answer(101)
        print(f"300-target batch refused and answered in {time.monotonic() - t0:.3f} s")
        driver.plan(driver.reachable(failsafe.MAX_TARGETS, seed=3), driver.truth, 200, 201)
        assert driver.wait(lambda: len(driver.got["joints"]) > 0, 120), "the batch did not start"
        client = driver.node.create_client(ListParameters, "/arm_driver/list_parameters")
        assert driver.wait(client.service_is_ready, 30), "no parameter service"
        latency = []
        for _ in range(5):
            t0 = time.monotonic()
            future = client.call_async(ListParameters.Request())
            assert driver.wait(future.done, 60), "list_parameters unanswered"
            latency.append(time.monotonic() - t0)
        print(f"list_parameters while probing: median {np.median(latency):.3f} s, max {max(latency):.3f} s "
              f"over {len(latency)} calls")
        t0 = time.monotonic()
        driver.stop.publish(String(data="benchmark"))
        driver.answer(201)
        print(f"/probemde/stop to the answer: {time.monotonic() - t0:.3f} s")
        status = driver.arm_status()
        print(f"probed {status.probes}, cancelled {status.outcome_counts.get('cancelled')}")
    finally:
        stop(*driver.procs)
        graph.close()
    print("command: python -m bench.arm_driver_latency")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
