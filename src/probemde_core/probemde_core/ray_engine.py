"""The 'ray' engine of ``engine.map_tasks``: a pool of actors on a Ray cluster, each holding the task.

The driver puts the task once in Ray's object store; every actor takes one thread budget (``num_cpus``) and
keeps the task (a loaded ensemble, planners, an arm world) for all the items it is handed, one at a time, so
fast and slow items balance. Before the actors start, ``per_node`` runs once on each node, one node after
another (the numba kernels are compiled into a cache that concurrent writers would corrupt). An actor that dies
(its process killed, its node lost) is replaced and its item handed out again.

Without an address (``--address`` or RAY_ADDRESS) a local instance is started on the loopback interface, sized
to the workers asked for, and shut down afterwards; with one, the run joins that cluster.
"""
from __future__ import annotations

import os
import re
from collections import Counter, deque
from typing import Any, Callable, Iterable, Sequence

from .errors import ProbeMDEError
from .precision import PORTABLE_ENV

#: environment variables the driver hands to every worker (where set): the config directory and the like, and the
#: kernel pins of precision 'portable' (precision.PORTABLE_ENV)
FORWARDED_ENV_PREFIX = "PROBEMDE_"


class _Worker:
    """One actor: the task, and the torch threads it may use."""

    def __init__(self, task: Callable[[Any], Any], threads: int):
        import torch

        torch.set_num_threads(int(threads))
        self.task = task

    def run(self, item: Any) -> Any:
        return self.task(item)


def _run_on_node(fn: Callable[[], Any]) -> None:
    fn()


def start_ray(address: str | None, num_cpus: int | None):
    """ray, initialised: joined to ``address`` (or RAY_ADDRESS), else a local instance on 127.0.0.1 with
    ``num_cpus``; and whether this call started it (then the caller shuts it down)."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    if not address:
        # read when ray is imported: a local instance then registers its node at 127.0.0.1, not the outward address
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:                                      # pragma: no cover - ray is in requirements.txt
        raise ProbeMDEError("--engine ray needs the 'ray' package (pip install 'ray>=2.60')") from None
    if ray.is_initialized():
        return ray, False
    env = {k: v for k, v in os.environ.items() if k.startswith(FORWARDED_ENV_PREFIX) or k in PORTABLE_ENV}
    options: dict[str, Any] = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=True,
                                   runtime_env={"env_vars": env} if env else None)
    try:
        if address:
            ray.init(address=address, **options)
        else:
            # 'local': a new instance, never one that `ray start` (or another run) left on this machine
            ray.init(address="local", num_cpus=num_cpus, _node_ip_address="127.0.0.1", **options)
    except ConnectionError as e:
        raise ProbeMDEError(f"cannot reach the Ray cluster at {address}: {e}") from None
    return ray, True


def _died_errors(ray) -> tuple[type[BaseException], ...]:
    """Ray's exceptions for a worker or node that died under a task (not the task's own error)."""
    names = ("RayActorError", "WorkerCrashedError", "NodeDiedError", "ObjectLostError", "OwnerDiedError",
             "LocalRayletDiedError")
    return tuple(getattr(ray.exceptions, n) for n in names if hasattr(ray.exceptions, n))


def _reason(error: BaseException) -> str:
    """The line of a Ray error that says why the worker died (e.g. its task could not be unpickled there)."""
    found = re.findall(r"\b(\w+(?:Error|Exception): [^\n]+)", str(error))
    return found[-1].strip() if found else type(error).__name__


def ray_map(task: Callable[[Any], Any], items: Sequence[Any], workers: int | None = None, address: str | None = None,
            progress: Callable[[Iterable], Iterable] | None = None,
            on_result: Callable[[Any, Any], None] | None = None, threads_per_task: int = 1,
            per_node: Callable[[], Any] | None = None, retries: int = 3, gpus_per_task: float = 0.0) -> list:
    """``engine.map_tasks`` on Ray (see there)."""
    if not items:
        return []
    threads = max(1, int(threads_per_task))
    ray, started = start_ray(address, None if workers is None else int(workers) * threads)
    try:
        return _map(ray, task, items, workers, progress, on_result, threads, per_node, retries, float(gpus_per_task))
    finally:
        if started:
            ray.shutdown()


def _map(ray, task, items, workers, progress, on_result, threads, per_node, retries, gpus: float) -> list:
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    if per_node is not None:
        warm = ray.remote(num_cpus=0, max_retries=retries)(_run_on_node)
        for node in (n for n in ray.nodes() if n.get("Alive")):
            ray.get(warm.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node["NodeID"], soft=False))
                    .remote(per_node))
    resources = ray.cluster_resources()
    if gpus and not resources.get("GPU"):                # the workers would wait for a GPU for ever
        raise ProbeMDEError("the tasks need a GPU each and the Ray cluster has none (ray start --num-gpus N, or "
                            "run them on the CPU)")
    if workers is None:
        workers = max(1, int(resources.get("CPU", 1)) // threads)
        if gpus:
            workers = max(1, min(workers, int(resources["GPU"] / gpus)))
    pool = _Pool(ray, ray.remote(num_cpus=threads, num_gpus=gpus, max_restarts=0, max_task_retries=0)(_Worker),
                 ray.put(task), threads, items, retries)
    try:
        for _ in range(min(int(workers), len(items))):
            pool.start_worker()
        done = pool.finished(on_result)
        for _ in (progress(done) if progress is not None else done):
            pass
    finally:
        pool.stop()
    return pool.results


class _Pool:
    """The actors of one map and the items they hold. A worker gets items only once it has started (one still
    waiting for room on the cluster holds none), one at a time; one that dies is replaced and its item handed out
    again, up to ``retries`` times per item."""

    def __init__(self, ray, actor_class, task_ref, threads: int, items: Sequence[Any], retries: int):
        self.ray, self.actor_class, self.task_ref, self.threads = ray, actor_class, task_ref, threads
        self.items, self.retries = items, retries
        self.died = _died_errors(ray)
        self.queue = deque(range(len(items)))
        self.running: dict[Any, tuple[Any, int]] = {}        # result ref -> (actor, item index)
        self.starting: dict[Any, Any] = {}                   # ready ref -> actor
        self.failures: Counter = Counter()
        self.failed_starts = 0
        self.results: list = [None] * len(items)

    def start_worker(self) -> None:
        actor = self.actor_class.remote(self.task_ref, self.threads)
        self.starting[actor.__ray_ready__.remote()] = actor

    def give(self, actor) -> None:
        """The next item to ``actor``, or, with none left, the actor's end."""
        if self.queue:
            i = self.queue.popleft()
            self.running[actor.run.remote(self.items[i])] = (actor, i)
        else:
            self.ray.kill(actor, no_restart=True)

    def finished(self, on_result):
        """Yield each item's index as it finishes (after ``on_result``); raise a task's own error."""
        ray = self.ray
        while self.running or (self.queue and self.starting):
            (ref,), _ = ray.wait([*self.running, *self.starting], num_returns=1)
            if ref in self.starting:
                actor = self.starting.pop(ref)
                try:
                    ray.get(ref)
                except self.died as e:                       # it could not start (e.g. the task does not load)
                    self.failed_starts += 1
                    if self.failed_starts > self.retries and not self.running:
                        raise ProbeMDEError(f"{self.failed_starts} workers failed to start (the last: "
                                            f"{_reason(e)})") from None
                    self.start_worker()
                    continue
                self.give(actor)
                continue
            actor, i = self.running.pop(ref)
            try:
                value = ray.get(ref)
            except ray.exceptions.RayTaskError as e:          # the task's own error: the caller's to see
                cause = getattr(e, "cause", None)
                raise (cause if isinstance(cause, Exception) else ProbeMDEError(str(e))) from None
            except self.died as e:
                self.failures[i] += 1
                if self.failures[i] > self.retries:
                    raise ProbeMDEError(f"item {self.items[i]!r} failed on {self.failures[i]} workers (the last: "
                                        f"{_reason(e)}); giving up") from None
                self.queue.appendleft(i)
                ray.kill(actor, no_restart=True)
                self.start_worker()                  # a fresh worker, wherever there is room, when there is
                continue
            self.results[i] = value
            if on_result is not None:
                on_result(self.items[i], value)
            self.give(actor)
            yield i

    def stop(self) -> None:
        """End every worker still held (on a joined cluster they would hold their CPUs)."""
        for actor in [a for a, _ in self.running.values()] + list(self.starting.values()):
            try:
                self.ray.kill(actor, no_restart=True)
            except Exception:                        # noqa: BLE001 - already gone
                pass
