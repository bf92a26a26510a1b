"""The simulated Table I benchmark (paper, "Experimental Setup", "Baselines", "Evaluation Metrics").

For each held-out scene (test seed range of config/dataset.yaml) the world renders the scene at the
ensemble's resolution and the ensemble predicts with no touches. Each strategy then runs its own
``ProbingLoop`` (the loop the live session runs) for ``iterations`` x ``per_iteration`` probes, choosing
among the world's allowed pixels (valid ground-truth depth, and the arm's reach with ``--probe arm``);
a probe's depth comes from the world's touch (default: ground truth at the pixel, as in the paper's
simulation). Metrics (``metrics.depth_metrics``, over valid pixels) are taken after every iteration,
with the quality of the ensemble's uncertainty (``uncertainty_quality.uncertainty_metrics``) and U_total,
and the RGB-only model gives the single ``no_sparse`` entry. ``results.BenchmarkResult`` aggregates
them (mean +/- 95 % CI, paired comparisons, timings).

Strategies of one scene share the 0-probe prediction; at each iteration the predictions of all
strategies run as one ensemble batch (same numbers as one at a time, less wall time); each
prediction's time is reported as its share of the batch.
"""
from __future__ import annotations

import time
import warnings
from collections import Counter
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..arm.body import std_of_m
from ..config import split_of_seed, split_seed_ranges
from ..errors import ProbeMDEError
from ..loop.probing_loop import ProbingLoop
from ..metrics import depth_metrics
from ..engine import check_engine, map_tasks
from ..planning import make_planner, planner_names
from .results import NO_SPARSE, REFERENCE, BenchmarkResult, SceneResult, StrategyRun
from .stats import json_clean
from ..streams import run_generator
from .uncertainty_quality import depth_variance_m2, uncertainty_metrics
from ..sensing import TouchSensor, make_touch_sensor

__all__ = ["NO_SPARSE", "REFERENCE", "strategy_names", "check_seeds", "resolve_strategies", "run_scene",
           "benchmark_config", "run_benchmark", "make_planner", "BenchmarkResult", "SceneResult", "StrategyRun"]


def check_seeds(seeds: Sequence[int], split: str = "test") -> None:
    """Refuse seeds outside ``split``'s range (held-out scenes must never be training or tuning scenes)."""
    ranges = split_seed_ranges()
    if split not in ranges:
        raise ProbeMDEError(f"config/dataset.yaml has no '{split}' seed range")
    lo, hi = ranges[split]
    bad = [int(s) for s in seeds if not lo <= int(s) < hi]
    if bad:
        where = split_of_seed(bad[0])
        raise ProbeMDEError(f"scene seed {bad[0]} is outside the {split} range {lo}:{hi} of config/dataset.yaml"
                            + (f" (it is a {where} scene)" if where else "")
                            + f"; {split} scenes only, e.g. --seeds {lo}:{lo + 50}")


def strategy_names() -> tuple[str, ...]:
    """Every strategy the benchmark knows, in the report's row order: no_sparse, then every registered planner."""
    return (NO_SPARSE,) + planner_names()


def resolve_strategies(names: Iterable[str]) -> list[str]:
    """Check strategy names and order them as the paper's table does."""
    names = list(dict.fromkeys(names))
    known = strategy_names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ProbeMDEError(f"unknown strategy '{unknown[0]}' (expected some of {', '.join(known)})")
    if not names:
        raise ProbeMDEError("no strategy to benchmark")
    return [n for n in known if n in names]


def _uncertainty(prediction: Any, gt: np.ndarray, uncertainty: str) -> dict:
    """uncertainty_metrics of one prediction, U taken as a depth variance in m^2 whatever the ensemble's U is."""
    return uncertainty_metrics(prediction.depth, depth_variance_m2(prediction.depth, prediction.variance, uncertainty),
                               gt)


def run_scene(ensemble: Any, seed: int, planners: dict[str, Any], iterations: int, per_iteration: int,
              world: TouchSensor | None = None, rgb_only: Any = None, generator_seed: int = 0,
              keep_arrays: bool = False, retries: int = 0, min_gain_m2_per_s: float = 0.0) -> SceneResult:
    """Run every planner on scene ``seed`` for ``iterations`` x ``per_iteration`` probes; metrics after each.

    With ``min_gain_m2_per_s`` > 0 (needs a sensor that simulates its probing time, the arm) a strategy may
    stop early (``ProbingLoop``'s gain stop): its last entry is then repeated for the iterations it skipped,
    with no probes and no probing time added, so every strategy reports the whole budget's entries.
    """
    world = world if world is not None else make_touch_sensor("gt")
    w, h = ensemble.resolution
    t0 = time.perf_counter()
    frame = world.render(int(seed), w, h)
    render_s = time.perf_counter() - t0
    rgb = np.asarray(frame.rgb)
    gt = np.asarray(frame.depth, dtype=np.float64)
    if gt.shape != (h, w):
        raise ProbeMDEError(f"scene {seed} rendered as {gt.shape[1]}x{gt.shape[0]}, the ensemble needs {w}x{h}")
    allowed = world.allowed(frame)           # a mask, or one per prediction (e.g. the arm's reach in it)
    need = iterations * per_iteration
    if not callable(allowed):
        allowed = np.asarray(allowed, dtype=bool)
        if allowed.sum() < need:
            raise ProbeMDEError(f"scene {seed} has only {int(allowed.sum())} valid (and allowed) pixels, "
                                f"{need} probes needed")

    result = SceneResult(seed=int(seed), runs={}, render_s=render_s)
    if keep_arrays:
        result.rgb, result.depth_gt = rgb, gt.astype(np.float32)
    if rgb_only is not None:
        t0 = time.perf_counter()
        d = rgb_only.predict_depth(rgb)
        result.no_sparse_s = time.perf_counter() - t0
        result.no_sparse = depth_metrics(d, gt)
        if keep_arrays:
            result.no_sparse_depth = d
    if not planners:
        return result

    names = list(planners)
    for planner in (p for p in planners.values() if p.predicts_itself):
        planner.bind(ensemble)               # planners that predict (lookahead) plan with the measured ensemble
    t0 = time.perf_counter()
    first = ensemble.predict(rgb, np.zeros((0, 3)), gradient=iterations > 0)
    first_s = time.perf_counter() - t0
    m0 = depth_metrics(first.depth, gt)
    space = getattr(ensemble, "uncertainty", "depth")
    uq0 = _uncertainty(first, gt, space)
    current, loops, touchers = {}, {}, {}
    for n in names:
        run = StrategyRun(metrics=[m0], probes=[0], contacts=[0], ensemble_s=[first_s], uncertainty=[uq0],
                          u_total=[float(first.u_total)])
        if keep_arrays:
            run.predictions.append(first)
        result.runs[n] = run
        current[n] = first
        loops[n] = ProbingLoop(planners[n], (h, w), run_generator(generator_seed, seed, n), iterations=iterations,
                               per_iteration=per_iteration, retries=retries, allowed=allowed,
                               min_gain_m2_per_s=min_gain_m2_per_s)
        touchers[n] = world.toucher(frame, n)
        if world.simulates_time:                        # a sensor that simulates its probing time (the arm)
            run.probing_s.append(float(touchers[n].simulated_s))
        elif min_gain_m2_per_s > 0:
            raise ProbeMDEError("the gain stop needs probing times: touch with the simulated arm (--probe arm)")

    for it in range(1, iterations + 1):
        probing = []
        for n in names:
            run, loop = result.runs[n], loops[n]
            if loop.done:
                _repeat_last(run)
                continue
            t0 = time.perf_counter()
            targets = loop.next_targets(current[n], touchers[n].simulated_s if world.simulates_time else None)
            plan_s = time.perf_counter() - t0
            if targets is None and loop.stop_reason in ("gain", "epsilon"):
                run.stop_reason, run.stopped_at = loop.stop_reason, it - 1
                _repeat_last(run)
                continue
            if targets is None:
                raise ProbeMDEError(f"{n} stopped after {loop.attempts} probes on scene {seed} ({loop.stop_reason})")
            run.planning_s.append(plan_s)
            probing.append(n)
            touch_s = 0.0
            if world.sees_predictions:                     # a sensor that checks its body against the prediction
                touchers[n].see(current[n].depth, std_of_m(current[n].variance))
            while targets is not None:
                t0 = time.perf_counter()
                touched = touchers[n](targets)
                touch_s += time.perf_counter() - t0
                targets = loop.record(touched)
            run.touch_s.append(touch_s)
            if world.simulates_time:
                run.probing_s.append(float(touchers[n].simulated_s))
            record = loop.history[-1]
            run.failed_touches.append(record.failures)
            run.pixels.append(record.pixels)
            run.probes.append(loop.attempts)
            run.contacts.append(loop.contacts)
            run.sparse_points = loop.sparse_points
        if not probing:
            continue
        t0 = time.perf_counter()
        preds = ensemble.predict_batch([rgb] * len(probing), [loops[n].sparse_points for n in probing],
                                       gradient=it < iterations)
        share = (time.perf_counter() - t0) / len(probing)
        for n, p in zip(probing, preds):
            run = result.runs[n]
            run.metrics.append(depth_metrics(p.depth, gt))
            run.uncertainty.append(_uncertainty(p, gt, space))
            run.u_total.append(float(p.u_total))
            run.ensemble_s.append(share)
            if keep_arrays:
                run.predictions.append(p)
            current[n] = p
    for n in names:
        if world.reports_results:                            # a sensor that says why each probe ended (the arm)
            result.runs[n].outcomes = dict(Counter(r.status for r in touchers[n].results))
            result.runs[n].safety_stops = dict(Counter(r.safety_stop for r in touchers[n].results
                                                       if r.status == "safety_stop"))
            result.runs[n].body_press_m = [float(r.max_body_penetration_m) for r in touchers[n].results]
    return result


def _repeat_last(run: StrategyRun) -> None:
    """An iteration a stopped strategy skips: its last entry again, with nothing probed and no time spent
    (the timings, per iteration run, get no entry)."""
    run.failed_touches.append(0)
    run.pixels.append(np.zeros((0, 2), dtype=np.int64))
    for series in (run.metrics, run.probes, run.contacts, run.uncertainty, run.u_total, run.probing_s,
                   run.predictions):
        if series:
            series.append(series[-1])


def benchmark_config(ensemble: Any, seeds: Sequence[int], iterations: int, per_iteration: int,
                     strategies: Sequence[str], planner_config: dict[str, dict], world: TouchSensor,
                     split: str | None, generator_seed: int = 0, retries: int = 0, min_gain_m2_per_s: float = 0.0,
                     extra_config: dict | None = None) -> dict:
    """The ``config`` of a benchmark's JSON: what ran, on which scenes, with which ensemble and touch."""
    seeds = [int(s) for s in seeds]
    planned = [n for n in strategies if n != NO_SPARSE]
    return {"seeds": [seeds[0], seeds[-1] + 1] if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)) else seeds,
            "scenes": len(seeds), "split": split, "iterations": int(iterations),
            "per_iteration": int(per_iteration), "strategies": list(strategies),
            "resolution": list(ensemble.resolution), "generator_seed": int(generator_seed),
            "touch": getattr(world, "name", type(world).__name__),
            "planner_config": {n: json_clean(planner_config.get(n, {})) for n in planned},
            "ensemble": getattr(ensemble, "config", {}).get("directory"),
            "ensemble_members": getattr(ensemble, "size", None),
            "precision": getattr(ensemble, "precision", None),           # what 'auto' resolved to on this machine
            "uncertainty": getattr(ensemble, "uncertainty", "depth"), "units": "metres",
            "touch_correction": getattr(ensemble, "touch_correction", None),   # the index's (model.touch_correction)
            **({"retries": int(retries)} if retries else {}),
            **({"min_gain_m2_per_s": float(min_gain_m2_per_s)} if min_gain_m2_per_s else {}), **(extra_config or {})}


def run_benchmark(ensemble: Any, seeds: Sequence[int], iterations: int = 5, per_iteration: int = 5,
                  strategies: Sequence[str] | None = None, rgb_only: Any = None,
                  planner_config: dict[str, dict] | None = None, world: TouchSensor | None = None,
                  split: str | None = "test", generator_seed: int = 0, keep_arrays_for: Iterable[int] = (),
                  progress: Callable[[Iterable], Iterable] | None = None, extra_config: dict | None = None,
                  retries: int = 0, min_gain_m2_per_s: float = 0.0, jobs: int | None = 1, engine: str = "local",
                  address: str | None = None, on_scene: Callable[[SceneResult], None] | None = None,
                  provenance: Callable[[], dict] | None = None) -> BenchmarkResult:
    """Run the benchmark over ``seeds`` (all in ``split``'s range unless split is None, which warns).

    ``planner_config`` maps a strategy to its ``make_planner`` options. ``rgb_only`` is the
    no-sparse baseline model (needed when 'no_sparse' is among ``strategies``). ``progress`` wraps
    the scene iterator (e.g. a tqdm bar). ``world`` renders and touches (default: ground truth).
    ``jobs`` > 1 runs that many scenes at once in processes of one torch thread each, forked here (``engine``
    'local') or as the actors of a Ray cluster ('ray', at ``address``; jobs None: one per CPU of the cluster):
    the numbers of a one-thread run, each scene's timings its own process's (``engine.map_tasks``).
    ``on_scene`` sees each scene's result as it finishes (a run directory appends it); ``provenance``, called in
    the process that ran the scene, fills its ``SceneResult.provenance``.
    """
    world = world if world is not None else make_touch_sensor("gt")
    check_engine(engine, address)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ProbeMDEError("no scene seeds to benchmark")
    if len(set(seeds)) != len(seeds):
        raise ProbeMDEError("scene seeds repeat; each scene is benchmarked once")
    if iterations < 0 or per_iteration <= 0:
        raise ProbeMDEError(f"need iterations >= 0 and per_iteration >= 1, got {iterations} and {per_iteration}")
    if split is None:
        warnings.warn("benchmark seeds are not checked against the test range: results are not held-out numbers",
                      stacklevel=2)
    else:
        check_seeds(seeds, split)
    names = resolve_strategies(strategy_names() if strategies is None else strategies)
    if NO_SPARSE in names and rgb_only is None:
        raise ProbeMDEError("strategy no_sparse needs the RGB-only model (none given)")
    planner_config = dict(planner_config or {})
    stray = sorted(set(planner_config) - set(planner_names()))
    if stray:
        raise ProbeMDEError(f"planner options given for unknown strategy '{stray[0]}'")
    planners = {n: make_planner(n, **planner_config.get(n, {})) for n in names if n != NO_SPARSE}
    keep = set(int(s) for s in keep_arrays_for)
    config = benchmark_config(ensemble, seeds, iterations, per_iteration, names, planner_config, world, split,
                              generator_seed, retries, min_gain_m2_per_s, extra_config)
    if engine != "local" or (jobs or 1) > 1:
        config["jobs"] = None if jobs is None else int(jobs)
    if engine != "local":
        config["engine"] = engine

    def scene(seed: int) -> SceneResult:
        result = run_scene(ensemble, seed, planners, iterations, per_iteration, world=world,
                           rgb_only=rgb_only if NO_SPARSE in names else None, generator_seed=generator_seed,
                           keep_arrays=seed in keep, retries=retries, min_gain_m2_per_s=min_gain_m2_per_s)
        if provenance is not None:
            result.provenance = provenance()
        return result

    from ..sim.precompile import compile_kernels

    t_all = time.perf_counter()
    scenes = map_tasks(scene, seeds, engine=engine, workers=jobs, address=address, progress=progress,
                       on_result=None if on_scene is None else lambda _seed, result: on_scene(result),
                       per_node=compile_kernels)             # per_node: Ray only
    return BenchmarkResult(config=config, strategies=names, scenes=scenes, wall_s=time.perf_counter() - t_all)
