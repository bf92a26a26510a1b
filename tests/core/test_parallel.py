"""parallel.map_in_processes: tasks in forked workers, results in order, a worker's error raised in the caller.

The benchmark over it (`--jobs`) is tested in tests/core/test_benchmark_arm.py and tests/cli/test_cli_benchmark.py."""
import os

import numpy as np
import pytest

from probemde_core.errors import ProbeMDEError
from probemde_core.parallel import map_in_processes


def test_results_come_back_in_order_from_other_processes():
    table = np.arange(10.0) ** 2                  # inherited through fork, never pickled

    def task(i):
        return i, float(table[i]), os.getpid()

    out = map_in_processes(task, list(range(10)), jobs=2)
    assert [(i, v) for i, v, _ in out] == [(i, float(i * i)) for i in range(10)]
    assert os.getpid() not in {pid for *_, pid in out}, "the tasks ran in workers"
    seen = []
    assert map_in_processes(task, [3, 1], jobs=1, progress=lambda it: (seen.append(x) or x for x in it))[0][2] \
        == os.getpid() and len(seen) == 2, "one job: here, through the progress wrapper"


def test_a_task_error_is_raised_in_the_caller_and_bad_job_counts_are_refused():
    def task(i):
        if i == 2:
            raise ProbeMDEError(f"scene {i} failed")
        return i

    with pytest.raises(ProbeMDEError, match="scene 2 failed"):
        map_in_processes(task, [0, 1, 2, 3], jobs=2)
    with pytest.raises(ProbeMDEError, match="at least one job"):
        map_in_processes(task, [0], jobs=0)


def test_after_an_error_the_workers_are_gone_and_the_earlier_results_were_handed_over():
    """An error mid-run: the results before it reach on_result, no worker outlives the call, the cause is shown."""
    import multiprocessing

    def task(i):
        if i == 3:
            raise ValueError("bad scene")
        if i > 3:
            import time
            time.sleep(60)                           # a long task still running when the error comes back
        return i * 10

    seen = []
    with pytest.raises(ValueError, match="bad scene") as raised:
        map_in_processes(task, list(range(8)), jobs=2, on_result=lambda item, result: seen.append((item, result)))
    assert seen == [(0, 0), (1, 10), (2, 20)]
    assert "in task" in str(raised.value.__cause__), "the worker's traceback is the cause"
    assert multiprocessing.active_children() == []


def test_a_result_that_cannot_be_sent_back_is_an_error_that_names_it():
    def task(i):
        return lambda: i                             # a closure does not pickle

    with pytest.raises(ProbeMDEError, match="task 0's result could not be sent back"):
        map_in_processes(task, [0, 1], jobs=2)
