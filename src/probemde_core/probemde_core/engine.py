"""Where independent tasks run: 'local' (this process, or forked processes on this machine) or 'ray' (the actors
of a Ray cluster: a laptop's local instance, a lab's workstations, a Slurm allocation).

One call, ``map_tasks``, for the benchmark's scenes, a dataset's scenes and an ensemble's models. The task is a
callable of one item; its results come back in item order, and ``on_result`` sees each as it arrives (a run
directory appends its rows there). Ray is imported only when asked for.
"""
from __future__ import annotations

from typing import Any, Callable, Iterable, Sequence

from .errors import ProbeMDEError
from .parallel import map_in_processes

#: the engines a command may run on (``--engine``)
ENGINES = ("local", "ray")

__all__ = ["ENGINES", "map_tasks", "check_engine"]


def check_engine(engine: str, address: str | None = None) -> None:
    """ProbeMDEError for an unknown engine, or an address given to the local one."""
    if engine not in ENGINES:
        raise ProbeMDEError(f"unknown engine '{engine}' (expected one of {', '.join(ENGINES)})")
    if address and engine != "ray":
        raise ProbeMDEError("--address names a Ray cluster: use it with --engine ray")


def map_tasks(task: Callable[[Any], Any], items: Sequence[Any], engine: str = "local", workers: int | None = 1,
              address: str | None = None, progress: Callable[[Iterable], Iterable] | None = None,
              on_result: Callable[[Any, Any], None] | None = None, threads_per_task: int = 1,
              per_node: Callable[[], Any] | None = None, retries: int = 3, gpus_per_task: float = 0.0) -> list:
    """[task(i) for i in items] on ``engine``, in item order.

    local: ``workers`` forked processes of one torch thread each (in this process when 1; ``per_node`` is for Ray
    only, as ``make venv`` compiled this machine's kernels). ray: ``workers`` actors (None: as many as the cluster
    has CPUs for ``threads_per_task`` each), each holding the task, after ``per_node`` ran once on every node (e.g.
    compiling the numba kernels into that node's cache); an item whose worker or node died is retried on a fresh
    worker up to ``retries`` times; ``gpus_per_task`` > 0 gives each Ray worker that share of a GPU. ``progress``
    wraps the iterator of finished items; ``on_result(item, result)`` is called in this process as each finishes
    (in any order with Ray). A task's own error is raised here.
    """
    check_engine(engine, address)
    items = list(items)
    if engine == "ray":
        from .ray_engine import ray_map

        return ray_map(task, items, workers=workers, address=address, progress=progress, on_result=on_result,
                       threads_per_task=threads_per_task, per_node=per_node, retries=retries,
                       gpus_per_task=gpus_per_task)
    return map_in_processes(task, items, workers or 1, progress, on_result=on_result)
