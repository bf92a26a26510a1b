"""Independent tasks (the benchmark's scenes) in forked worker processes, one torch thread each, results in order.

The task is inherited through fork, not pickled (it may hold a loaded ensemble, planners and an arm world); only
item indices and the results cross between processes. Scenes draw their generators from their own seeds, so the
numbers are those of a one-process run with one torch thread.

Each worker has its own pipe and the parent hands out the next index as a worker answers; on an error, a dead
worker or Ctrl-C the workers are killed outright. (multiprocessing.Pool's terminate shares one queue lock
between all workers and once stalled a test run for minutes after a task's error.)
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import traceback
from multiprocessing.connection import Connection, wait
from typing import Any, Callable, Iterable, Iterator, Sequence

from .errors import ProbeMDEError

#: seconds a killed worker gets to be reaped before it is left to init
_REAP_TIMEOUT_S = 5.0


def map_in_processes(task: Callable[[Any], Any], items: Sequence[Any], jobs: int = 1,
                     progress: Callable[[Iterable], Iterable] | None = None,
                     on_result: Callable[[Any, Any], None] | None = None) -> list:
    """[task(i) for i in items], in ``jobs`` forked processes when jobs > 1 (here, in this process, when 1).

    ``progress`` wraps the iterator of results (e.g. a tqdm bar); ``on_result(item, result)`` sees each result
    here, in order, as it comes. A task's exception is raised here, after the results of the items before it.
    """
    jobs = int(jobs)
    if jobs < 1:
        raise ProbeMDEError(f"need at least one job, got {jobs}")
    items = list(items)
    if jobs == 1 or len(items) <= 1:
        return _collect(items, (task(i) for i in items), progress, on_result)
    if "fork" not in multiprocessing.get_all_start_methods():
        raise ProbeMDEError("running scenes in several processes needs the 'fork' start method (Linux, macOS); "
                            "use one job")
    results = _forked_results(task, items, min(jobs, len(items)))
    try:
        return _collect(items, results, progress, on_result)
    finally:
        results.close()                           # the workers are killed now, not when the generator is collected


def _forked_results(task: Callable[[Any], Any], items: list, jobs: int) -> Iterator[Any]:
    """task(item) for each item, in order, computed by ``jobs`` forked workers that take the next index as they finish."""
    context = multiprocessing.get_context("fork")
    workers: list[tuple[Any, Connection]] = []
    try:
        for _ in range(jobs):
            here, there = context.Pipe(duplex=True)
            process = context.Process(target=_serve, args=(task, items, there), daemon=True)
            process.start()
            there.close()
            workers.append((process, here))
        yield from _dispatch(workers, len(items))
    finally:
        _stop(workers)


def _dispatch(workers: list[tuple[Any, Connection]], count: int) -> Iterator[Any]:
    """Hand out indices 0..count-1 as workers free up; yield the results in index order, raising the first error."""
    done: dict[int, tuple[bool, Any]] = {}
    busy: dict[Connection, int] = {}
    next_index = 0
    first_error: int | None = None
    for _process, connection in workers:
        if next_index < count:
            connection.send(next_index)
            busy[connection] = next_index
            next_index += 1
    sentinels = {process.sentinel: connection for process, connection in workers}
    for wanted in range(count):
        while wanted not in done:
            ready = wait(list(busy) + [s for s, c in sentinels.items() if c in busy])
            for handle in ready:
                connection = handle if isinstance(handle, Connection) else sentinels[handle]
                if connection not in busy:
                    continue
                index = busy.pop(connection)
                try:
                    done[index] = connection.recv()
                except (EOFError, OSError):
                    raise ProbeMDEError(f"a worker process died while running task {index} "
                                        "(out of memory, or killed)") from None
                except Exception as error:  # noqa: BLE001 - e.g. an exception class that does not unpickle
                    raise ProbeMDEError(f"task {index}'s reply could not be read: {error}") from None
                if not done[index][0] and (first_error is None or index < first_error):
                    first_error = index
                if next_index < count and first_error is None:
                    connection.send(next_index)
                    busy[connection] = next_index
                    next_index += 1
        ok, value = done.pop(wanted)
        if not ok:
            error, remote_traceback = value
            raise error from _RemoteTraceback(remote_traceback)
        yield value


class _RemoteTraceback(Exception):
    """The worker's traceback, shown as the cause of the error raised here."""

    def __str__(self) -> str:
        return "\n" + str(self.args[0])


def _serve(task: Callable[[Any], Any], items: list, connection: Connection) -> None:
    """A worker: one torch thread, Ctrl-C left to the parent; run task(items[i]) for each index sent, reply (ok, value)."""
    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    while True:
        try:
            index = connection.recv()
        except EOFError:
            return
        try:
            reply = (True, task(items[index]))
        except BaseException as error:  # noqa: BLE001 - the parent raises it
            reply = (False, (error, traceback.format_exc()))
        try:
            connection.send(reply)
        except Exception as error:  # noqa: BLE001 - a result or an error that does not pickle
            what = "result" if reply[0] else "error"
            unsent = ProbeMDEError(f"task {index}'s {what} could not be sent back to the parent "
                                   f"({type(error).__name__}: {error}): {reply[1]!r}"[:2000])
            connection.send((False, (unsent, traceback.format_exc())))


def _stop(workers: list[tuple[Any, Connection]]) -> None:
    """Kill the workers (they may be mid-task after an error or Ctrl-C) and reap them."""
    for process, connection in workers:
        connection.close()
        if process.is_alive():
            try:
                os.kill(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    for process, _connection in workers:
        process.join(_REAP_TIMEOUT_S)


def _collect(items: Sequence[Any], results: Iterable, progress: Callable[[Iterable], Iterable] | None,
             on_result: Callable[[Any, Any], None] | None) -> list:
    """The results in order, through the progress bar, each handed to ``on_result`` with its item."""
    out = []
    for item, result in zip(items, progress(results) if progress is not None else results):
        if on_result is not None:
            on_result(item, result)
        out.append(result)
    return out
