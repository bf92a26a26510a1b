"""Independent tasks (the benchmark's scenes) in forked worker processes, one torch thread each, results in order.

The task is inherited through fork, not pickled (it may hold a loaded ensemble, planners and an arm world); only
the items and the results cross between processes. Scenes draw their generators from their own seeds, so the
numbers are those of a one-process run with one torch thread.
"""
from __future__ import annotations

import multiprocessing
import signal
from typing import Any, Callable, Iterable, Sequence

from .errors import ProbeMDEError

_TASK: Callable[[Any], Any] | None = None


def _init_worker() -> None:
    """One torch thread per worker (jobs share the cores); Ctrl-C is the parent's to handle."""
    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)


def _call(item: Any) -> Any:
    assert _TASK is not None, "map_in_processes sets the task before it forks"
    return _TASK(item)


def map_in_processes(task: Callable[[Any], Any], items: Sequence[Any], jobs: int = 1,
                     progress: Callable[[Iterable], Iterable] | None = None,
                     on_result: Callable[[Any, Any], None] | None = None) -> list:
    """[task(i) for i in items], in ``jobs`` forked processes when jobs > 1 (here, in this process, when 1).

    ``progress`` wraps the iterator of results (e.g. a tqdm bar); ``on_result(item, result)`` sees each result
    here, in order, as it comes. A task's exception is raised here.
    """
    global _TASK
    jobs = int(jobs)
    if jobs < 1:
        raise ProbeMDEError(f"need at least one job, got {jobs}")
    if jobs == 1 or len(items) <= 1:
        return _collect(items, (task(i) for i in items), progress, on_result)
    if "fork" not in multiprocessing.get_all_start_methods():
        raise ProbeMDEError("running scenes in several processes needs the 'fork' start method (Linux, macOS); "
                            "use one job")
    _TASK = task
    try:
        with multiprocessing.get_context("fork").Pool(min(jobs, len(items)), initializer=_init_worker) as pool:
            return _collect(items, pool.imap(_call, items), progress, on_result)
    finally:
        _TASK = None


def _collect(items: Sequence[Any], results: Iterable, progress: Callable[[Iterable], Iterable] | None,
             on_result: Callable[[Any, Any], None] | None) -> list:
    """The results in order, through the progress bar, each handed to ``on_result`` with its item."""
    out = []
    for item, result in zip(items, progress(results) if progress is not None else results):
        if on_result is not None:
            on_result(item, result)
        out.append(result)
    return out
