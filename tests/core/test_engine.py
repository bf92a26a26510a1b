"""engine.map_tasks on both engines: the same results in item order, every result seen once as it arrives, a
task's error raised in the caller, and on Ray a worker killed mid-task losing and repeating nothing. Ray runs as a
real local instance on loopback (a node lost mid-run: test_engine_cluster.py)."""
import os
import subprocess
import sys

import pytest

from probemde_core.engine import check_engine, map_tasks
from probemde_core.errors import ProbeMDEError

ray = pytest.importorskip("ray")
# the workers cannot import this test module: its tasks travel by value (the project's travel by reference)
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def square(x: int) -> int:
    return x * x


def failing(x: int) -> int:
    if x == 2:
        raise ProbeMDEError(f"scene {x} has no valid pixels")
    return x



@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance of 2 CPUs for this module's tests (map_tasks joins it instead of starting its own)."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    yield ray
    ray.shutdown()


def test_both_engines_give_the_results_in_order_and_each_once_as_it_comes(local_ray):
    items = list(range(7))
    for engine, workers in (("local", 1), ("local", 2), ("ray", 2)):
        seen = []
        out = map_tasks(square, items, engine=engine, workers=workers, on_result=lambda i, r: seen.append((i, r)))
        assert out == [i * i for i in items], engine
        assert sorted(seen) == [(i, i * i) for i in items], engine         # once each, in any order on Ray


def test_a_tasks_own_error_reaches_the_caller_as_itself(local_ray):
    for engine in ("local", "ray"):
        with pytest.raises(ProbeMDEError, match="scene 2 has no valid pixels"):
            map_tasks(failing, [0, 1, 2, 3], engine=engine, workers=2)


def test_bad_engine_choices_are_one_clear_error():
    with pytest.raises(ProbeMDEError, match="unknown engine 'spark'"):
        check_engine("spark")
    with pytest.raises(ProbeMDEError, match="--address names a Ray cluster"):
        map_tasks(square, [1], engine="local", address="10.0.0.1:6379")


def test_a_worker_killed_mid_task_is_replaced_and_its_item_run_again(local_ray, tmp_path):
    marker = tmp_path / "killed_once"

    def dies_once_on_3(x: int) -> int:
        if x == 3 and not marker.exists():
            marker.write_text("x")
            os._exit(1)                        # the worker process dies with the item in hand
        return x * x

    seen = []
    out = map_tasks(dies_once_on_3, list(range(8)), engine="ray", workers=2,
                    on_result=lambda i, r: seen.append(i))
    assert marker.exists()
    assert out == [i * i for i in range(8)]
    assert sorted(seen) == list(range(8))                      # none lost, none twice


def test_an_item_that_kills_every_worker_is_given_up_after_its_retries(local_ray):
    def always_dies(x: int) -> int:
        if x == 1:
            os._exit(1)
        return x

    with pytest.raises(ProbeMDEError, match=r"item 1 failed on 2 workers .*giving up"):
        map_tasks(always_dies, [0, 1, 2], engine="ray", workers=2, retries=1)


class Unloadable:
    """A task that cannot be rebuilt in a worker (as one naming a module the workers lack)."""

    def __call__(self, x: int) -> int:
        return x

    def __getstate__(self) -> dict:
        return {"held": True}

    def __setstate__(self, state: dict) -> None:
        raise RuntimeError("this task does not load here")


def test_workers_that_cannot_start_say_why(local_ray):
    with pytest.raises(ProbeMDEError, match="workers failed to start .*this task does not load here"):
        map_tasks(Unloadable(), [0, 1], engine="ray", workers=1, retries=1)


def test_the_local_engine_never_imports_ray():
    code = ("import sys\nfrom probemde_core.engine import map_tasks\nimport probemde_core.evaluation.benchmark\n"
            "assert map_tasks(abs, [-1, 2], workers=2) == [1, 2]\nprint('ray' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stderr


def test_tasks_that_need_a_gpu_are_refused_by_a_cluster_without_one(local_ray):
    with pytest.raises(ProbeMDEError, match="need a GPU each and the Ray cluster has none"):
        map_tasks(abs, [-1, 2], engine="ray", workers=1, gpus_per_task=1.0)
