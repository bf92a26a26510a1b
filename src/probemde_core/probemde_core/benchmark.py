"""The simulated Table I benchmark (paper, "Experimental Setup", "Baselines", "Evaluation Metrics").

For each held-out scene (test seed range of config/dataset.yaml) the scene is rendered at the
ensemble's resolution and the ensemble predicts with no touches. Each strategy then adds
``per_iteration`` probe points per iteration for ``iterations`` iterations, choosing only pixels
with valid ground-truth depth; a probe's depth comes from ``touch`` (default: the ground-truth
depth at the pixel, as in the paper's simulation; an arm model can be swapped in). Metrics
(``metrics.depth_metrics``, over valid pixels) are taken after every iteration, and the RGB-only
model gives the single ``no_sparse`` entry. Results are aggregated across scenes as mean +/- 95 %
confidence half-width (Student t), with a paired comparison of probemde against every baseline
at the final probe count, and planning / ensemble timings.

Strategies of one scene share the 0-probe prediction; at each iteration the predictions of all
strategies run as one ensemble batch (same numbers as one at a time, less wall time); each
prediction's time is reported as its share of the batch.
"""
from __future__ import annotations

import math
import time
import warnings
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy import stats

from .benchmark_report import LABELS, LOWER_IS_BETTER, markdown_report
from .config import split_of_seed, split_seed_ranges
from .errors import ProbeMDEError
from .metrics import METRIC_KEYS, depth_metrics
from .planners import PLANNER_NAMES, make_planner
from .prediction import Prediction

NO_SPARSE = "no_sparse"
#: Every strategy name the benchmark knows, in the paper's row order.
STRATEGY_NAMES = (NO_SPARSE,) + PLANNER_NAMES
STRATEGY_LABELS = LABELS
#: The method whose paired differences against each baseline are reported.
REFERENCE = "probemde"

#: touch(frame, pixels (n, 2) int (u, v)) -> (n, 3) float (u, v, depth_m); a row with non-finite
#: depth is a failed touch (the pixel still counts as probed and is not chosen again).
TouchFn = Callable[[Any, np.ndarray], np.ndarray]
#: render(seed, width, height) -> a frame with ``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) metres.
RenderFn = Callable[[int, int, int], Any]


def ground_truth_touch(frame: Any, pixels: np.ndarray) -> np.ndarray:
    """The paper's simulated touch: the ground-truth depth at each chosen pixel."""
    px = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    depth = np.asarray(frame.depth, dtype=np.float64)[px[:, 1], px[:, 0]]
    return np.column_stack([px.astype(np.float64), depth])


def render_seed(seed: int, width: int, height: int) -> Any:
    """The benchmark scene of ``seed`` rendered at width x height."""
    from .scene import AirwayScene

    return AirwayScene.from_seed(int(seed)).render(int(width), int(height))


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


def resolve_strategies(names: Iterable[str]) -> list[str]:
    """Check strategy names and order them as the paper's table does."""
    names = list(dict.fromkeys(names))
    unknown = [n for n in names if n not in STRATEGY_NAMES]
    if unknown:
        raise ProbeMDEError(f"unknown strategy '{unknown[0]}' (expected some of {', '.join(STRATEGY_NAMES)})")
    if not names:
        raise ProbeMDEError("no strategy to benchmark")
    return [n for n in STRATEGY_NAMES if n in names]


# ----------------------------------------------------------------------------- statistics

def mean_ci95(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and 95 % confidence half-width (Student t, n - 1 dof; None for fewer than two values)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), None
    if len(x) < 2:
        return float(x.mean()), None
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean()), float(half)


def summarise_runs(per_scene: Sequence[Sequence[dict]], probes: Sequence[int]) -> list[dict]:
    """The ``results`` entries of one strategy: per probe count, mean and ci95 of every metric across scenes.

    ``per_scene[s][i]`` is the metrics dict of scene s after ``probes[i]`` probes (also used by
    ``probemde session`` / ``eval`` for their single strategy).
    """
    entries = []
    for i, n in enumerate(probes):
        mean, ci = {}, {}
        for k in METRIC_KEYS:
            mean[k], ci[k] = mean_ci95([run[i][k] for run in per_scene])
        entries.append({"probes": int(n), "mean": mean, "ci95": ci, "scenes": len(per_scene)})
    return entries


def paired_comparison(ours: Sequence[dict], theirs: Sequence[dict]) -> dict:
    """Per metric: paired differences ours - theirs across scenes; mean, ci95, t-test and Wilcoxon p, who wins."""
    out = {}
    for k in METRIC_KEYS:
        a = np.array([m[k] for m in ours], dtype=np.float64)
        b = np.array([m[k] for m in theirs], dtype=np.float64)
        ok = np.isfinite(a) & np.isfinite(b)
        d = a[ok] - b[ok]
        mean, half = mean_ci95(d)
        p_t = p_w = None
        if len(d) >= 2 and np.any(d != 0):
            p_t = float(stats.ttest_rel(a[ok], b[ok]).pvalue)
            try:
                p_w = float(stats.wilcoxon(d).pvalue)
            except ValueError:
                p_w = None
        better = (mean < 0) if LOWER_IS_BETTER[k] else (mean > 0)
        out[k] = {"mean_difference": mean, "ci95": half, "p_ttest": p_t, "p_wilcoxon": p_w,
                  "scenes": int(len(d)), "reference_better": bool(better) if np.any(d != 0) else None}
    return out


def _timing_summary(seconds: Sequence[float]) -> dict:
    x = np.asarray(seconds, dtype=np.float64) * 1e3
    if len(x) == 0:
        return {"mean_ms": None, "median_ms": None, "p95_ms": None, "count": 0}
    return {"mean_ms": float(x.mean()), "median_ms": float(np.median(x)), "p95_ms": float(np.percentile(x, 95)),
            "count": int(len(x))}


# ----------------------------------------------------------------------------- one scene

@dataclass
class StrategyRun:
    """What one strategy did on one scene."""

    metrics: list[dict] = field(default_factory=list)          # after 0, k, 2k, ... probes
    probes: list[int] = field(default_factory=list)
    pixels: list[np.ndarray] = field(default_factory=list)      # chosen pixels per iteration (n, 2)
    sparse_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # what the ensemble got
    planning_s: list[float] = field(default_factory=list)
    touch_s: list[float] = field(default_factory=list)
    failed_touches: list[int] = field(default_factory=list)      # per iteration: probes that gave no depth
    ensemble_s: list[float] = field(default_factory=list)       # share of the batched predictions
    predictions: list[Prediction] = field(default_factory=list)  # only when kept (figures)


@dataclass
class SceneResult:
    """All strategies on one scene (arrays only kept when asked, for figures)."""

    seed: int
    runs: dict[str, StrategyRun]
    no_sparse: dict | None = None
    no_sparse_s: float | None = None
    render_s: float = 0.0
    rgb: np.ndarray | None = None
    depth_gt: np.ndarray | None = None
    no_sparse_depth: np.ndarray | None = None


def _rng(generator_seed: int, scene_seed: int, strategy: str) -> np.random.Generator:
    """An independent, order-free generator per (run, scene, strategy)."""
    return np.random.default_rng([int(generator_seed), int(scene_seed), zlib.crc32(strategy.encode())])


def run_scene(ensemble: Any, seed: int, planners: dict[str, Any], iterations: int, per_iteration: int,
              touch: TouchFn = ground_truth_touch, render: RenderFn = render_seed, rgb_only: Any = None,
              generator_seed: int = 0, keep_arrays: bool = False,
              allowed: Callable[[Any], np.ndarray] | None = None) -> SceneResult:
    """Run every planner on scene ``seed`` for ``iterations`` x ``per_iteration`` probes; metrics after each.

    ``allowed(frame)`` optionally restricts the pixels planners may choose (e.g. the arm's reach).
    """
    w, h = ensemble.resolution
    t0 = time.perf_counter()
    frame = render(int(seed), w, h)
    render_s = time.perf_counter() - t0
    rgb = np.asarray(frame.rgb)
    gt = np.asarray(frame.depth, dtype=np.float64)
    if gt.shape != (h, w):
        raise ProbeMDEError(f"scene {seed} rendered as {gt.shape[1]}x{gt.shape[0]}, the ensemble needs {w}x{h}")
    valid = np.isfinite(gt) & (gt > 0)
    if allowed is not None:
        valid &= np.asarray(allowed(frame), dtype=bool)
    need = iterations * per_iteration
    if valid.sum() < need:
        raise ProbeMDEError(f"scene {seed} has only {int(valid.sum())} valid (and allowed) pixels, {need} probes needed")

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
    t0 = time.perf_counter()
    first = ensemble.predict(rgb, np.zeros((0, 3)), gradient=iterations > 0)
    first_s = time.perf_counter() - t0
    m0 = depth_metrics(first.depth, gt)
    current = {}
    measured = {}
    rngs = {}
    for n in names:
        run = StrategyRun(metrics=[m0], probes=[0], ensemble_s=[first_s])
        if keep_arrays:
            run.predictions.append(first)
        result.runs[n] = run
        current[n] = first
        measured[n] = np.zeros((h, w), dtype=bool)
        rngs[n] = _rng(generator_seed, seed, n)

    for it in range(1, iterations + 1):
        for n in names:
            run = result.runs[n]
            t0 = time.perf_counter()
            px = planners[n].select(current[n], measured[n], per_iteration, rngs[n], mask=valid)
            run.planning_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            touched = np.asarray(touch(frame, px), dtype=np.float64).reshape(-1, 3)
            run.touch_s.append(time.perf_counter() - t0)
            measured[n][px[:, 1], px[:, 0]] = True
            ok = np.isfinite(touched).all(axis=1) & (touched[:, 2] > 0)
            run.failed_touches.append(int((~ok).sum()))
            good = touched[ok]
            # a touch re-projected elsewhere (arm mode) also marks where it landed as measured
            ru = np.clip(np.rint(good[:, 0]).astype(np.int64), 0, w - 1)
            rv = np.clip(np.rint(good[:, 1]).astype(np.int64), 0, h - 1)
            measured[n][rv, ru] = True
            run.sparse_points = np.concatenate([run.sparse_points, good])
            run.pixels.append(px)
            run.probes.append(run.probes[-1] + len(px))
        t0 = time.perf_counter()
        preds = ensemble.predict_batch([rgb] * len(names), [result.runs[n].sparse_points for n in names],
                                       gradient=it < iterations)
        share = (time.perf_counter() - t0) / len(names)
        for n, p in zip(names, preds):
            run = result.runs[n]
            run.metrics.append(depth_metrics(p.depth, gt))
            run.ensemble_s.append(share)
            if keep_arrays:
                run.predictions.append(p)
            current[n] = p
    return result


# ----------------------------------------------------------------------------- the benchmark

@dataclass
class BenchmarkResult:
    """Scene results plus what produced them; ``to_json()`` is the documented JSON form."""

    config: dict
    strategies: list[str]
    scenes: list[SceneResult]
    wall_s: float = 0.0

    def per_scene(self, strategy: str) -> list[list[dict]]:
        if strategy == NO_SPARSE:
            return [[s.no_sparse] for s in self.scenes]
        return [s.runs[strategy].metrics for s in self.scenes]

    def probes(self, strategy: str) -> list[int]:
        if strategy == NO_SPARSE:
            return [0]
        return self.scenes[0].runs[strategy].probes if self.scenes else []

    def results(self) -> dict[str, list[dict]]:
        return {s: summarise_runs(self.per_scene(s), self.probes(s)) for s in self.strategies}

    def paired(self) -> dict[str, dict]:
        """probemde vs every other strategy at the final probe count (no_sparse: its single entry)."""
        if REFERENCE not in self.strategies or not self.scenes:
            return {}
        ours = [run[-1] for run in self.per_scene(REFERENCE)]
        return {s: {"probes": self.probes(REFERENCE)[-1], "metrics": paired_comparison(
                    ours, [run[-1] for run in self.per_scene(s)])}
                for s in self.strategies if s != REFERENCE}

    def timing(self) -> dict:
        out: dict[str, Any] = {"wall_s": self.wall_s,
                               "render_s_per_scene": _timing_summary([s.render_s for s in self.scenes])}
        per: dict[str, Any] = {}
        for name in self.strategies:
            if name == NO_SPARSE:
                times = [s.no_sparse_s for s in self.scenes if s.no_sparse_s is not None]
                per[name] = {"planning_per_iteration": _timing_summary([]),
                             "ensemble_per_prediction": _timing_summary(times), "wall_s": float(sum(times))}
                continue
            runs = [s.runs[name] for s in self.scenes]
            plan = [t for r in runs for t in r.planning_s]
            ens = [t for r in runs for t in r.ensemble_s[1:]]
            wall = sum(sum(r.planning_s) + sum(r.touch_s) + sum(r.ensemble_s) for r in runs)
            per[name] = {"planning_per_iteration": _timing_summary(plan),
                         "ensemble_per_prediction": _timing_summary(ens),
                         "touch_per_iteration": _timing_summary([t for r in runs for t in r.touch_s]),
                         "wall_s": float(wall)}
        out["strategies"] = per
        firsts = [s.runs[n].ensemble_s[0] for s in self.scenes for n in list(s.runs)[:1]]
        out["ensemble_single_prediction"] = _timing_summary(firsts)
        return out

    def failed_touches(self) -> dict[str, int]:
        """Per strategy, probes that returned no depth (unreachable, no contact...): they count in the budget."""
        return {n: int(sum(sum(s.runs[n].failed_touches) for s in self.scenes)) for n in self.strategies
                if n != NO_SPARSE}

    def to_json(self, include_per_scene: bool = True) -> dict:
        """{"config", "results", "paired", "timing"[, "per_scene"]}; depths in metres."""
        doc = {"config": self.config, "results": self.results(), "paired": self.paired(), "timing": self.timing(),
               "failed_touches": self.failed_touches()}
        if include_per_scene:
            doc["per_scene"] = {s: {"seeds": [sc.seed for sc in self.scenes], "metrics": self.per_scene(s)}
                                for s in self.strategies}
        return _json_clean(doc)

    def markdown(self) -> str:
        """The Markdown report (Table I in the paper's format, RMSE and SqRel in millimetres)."""
        return markdown_report(self.to_json(include_per_scene=False))


def _json_clean(obj: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, so the JSON is strict."""
    if isinstance(obj, dict):
        return {k: _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def run_benchmark(ensemble: Any, seeds: Sequence[int], iterations: int = 5, per_iteration: int = 5,
                  strategies: Sequence[str] = STRATEGY_NAMES, rgb_only: Any = None,
                  planner_config: dict[str, dict] | None = None, touch: TouchFn = ground_truth_touch,
                  render: RenderFn = render_seed, split: str | None = "test", generator_seed: int = 0,
                  keep_arrays_for: Iterable[int] = (), progress: Callable[[Iterable], Iterable] | None = None,
                  extra_config: dict | None = None,
                  allowed: Callable[[Any], np.ndarray] | None = None) -> BenchmarkResult:
    """Run the benchmark over ``seeds`` (all in ``split``'s range unless split is None, which warns).

    ``planner_config`` maps a strategy to its ``make_planner`` options. ``rgb_only`` is the
    no-sparse baseline model (needed when 'no_sparse' is among ``strategies``). ``progress`` wraps
    the scene iterator (e.g. a tqdm bar).
    """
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
    names = resolve_strategies(strategies)
    if NO_SPARSE in names and rgb_only is None:
        raise ProbeMDEError("strategy no_sparse needs the RGB-only model (none given)")
    planner_config = dict(planner_config or {})
    stray = sorted(set(planner_config) - set(PLANNER_NAMES))
    if stray:
        raise ProbeMDEError(f"planner options given for unknown strategy '{stray[0]}'")
    planners = {n: make_planner(n, **planner_config.get(n, {})) for n in names if n != NO_SPARSE}
    keep = set(int(s) for s in keep_arrays_for)
    config = {"seeds": [seeds[0], seeds[-1] + 1] if seeds == list(range(seeds[0], seeds[-1] + 1)) else seeds,
              "scenes": len(seeds), "split": split, "iterations": int(iterations),
              "per_iteration": int(per_iteration), "strategies": names,
              "resolution": list(ensemble.resolution), "generator_seed": int(generator_seed),
              "touch": getattr(touch, "__name__", type(touch).__name__),
              "planner_config": {n: _json_clean(planner_config.get(n, {})) for n in planners},
              "ensemble": getattr(ensemble, "config", {}).get("directory"),
              "ensemble_members": getattr(ensemble, "size", None),
              "uncertainty": getattr(ensemble, "uncertainty", "depth"), "units": "metres",
              **(extra_config or {})}
    scenes = []
    t_all = time.perf_counter()
    it: Iterable[int] = progress(seeds) if progress is not None else seeds
    for seed in it:
        scenes.append(run_scene(ensemble, seed, planners, iterations, per_iteration, touch=touch, render=render,
                                rgb_only=rgb_only if NO_SPARSE in names else None,
                                generator_seed=generator_seed, keep_arrays=seed in keep, allowed=allowed))
    return BenchmarkResult(config=config, strategies=names, scenes=scenes, wall_s=time.perf_counter() - t_all)
