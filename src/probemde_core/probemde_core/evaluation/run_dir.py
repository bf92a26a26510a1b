"""A run directory: a benchmark planned before its first row, its rows appended as scenes finish, and reported
only from rows made by the plan's code, configs, weights, precision and numerics.

    DIR/plan.json    the seeds, the benchmark's arguments, the planner and its baselines, the test, the
                     multiplicity rule and the decision rule, and the provenance the rows must share
    DIR/rows.jsonl   one JSON line per (scene, strategy): its metrics after every iteration and what it did,
                     with the provenance of the process that ran it (``provenance.provenance``)

Rows are only ever appended, a scene's lines in one write; a run stopped mid-write leaves a torn scene, which the
next run cuts off before it appends. Any engine and any machine may add rows; ``check_rows`` refuses those that
differ from the plan in a deciding field, and names it.
"""
from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

import numpy as np
from scipy import stats

from ..errors import ProbeMDEError
from .paired_runs import paired
from .provenance import DECIDING, differences
from .results import NO_SPARSE, BenchmarkResult, SceneResult, StrategyRun
from .stats import json_clean

PLAN_FILE = "plan.json"
ROWS_FILE = "rows.jsonl"
#: paired tests a plan may name: Student's t on the per-scene differences, or Wilcoxon's signed-rank test
TESTS = ("t", "wilcoxon")
#: corrections over the planner's comparisons with several baselines
MULTIPLICITY = ("holm", "bonferroni", "none")
#: StrategyRun fields kept in a row (the predictions are not: arrays of every pixel)
_RUN_FIELDS = ("metrics", "probes", "contacts", "pixels", "sparse_points", "planning_s", "touch_s", "probing_s",
               "failed_touches", "ensemble_s", "uncertainty", "u_total", "outcomes", "safety_stops", "body_press_m",
               "stop_reason", "stopped_at")

__all__ = ["PLAN_FILE", "ROWS_FILE", "TESTS", "MULTIPLICITY", "make_plan", "write_plan", "read_plan", "plan_hash",
           "scene_rows", "append_scene", "read_rows", "cut_torn_tail", "finished_seeds", "check_rows",
           "result_from_rows", "decide", "decision_text", "status"]


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def decision_text(planner: str, baselines: list[str], metric: str, test: str, multiplicity: str,
                  alpha: float) -> str:
    """The decision rule in words, as the plan states it before the first row."""
    name = {"t": "paired t-test", "wilcoxon": "Wilcoxon signed-rank test"}[test]
    adjust = {"holm": f"Holm-adjusted over the {len(baselines)} baselines",
              "bonferroni": f"Bonferroni-adjusted over the {len(baselines)} baselines", "none": "unadjusted"}
    return (f"{planner} beats a baseline ({', '.join(baselines)}) when its mean {metric} after the budget is lower "
            f"and the two-sided {name} p over the scenes, {adjust[multiplicity]}, is below {alpha:g}; it loses "
            f"when higher with such a p; otherwise it ties")


def make_plan(seeds: tuple[int, int], benchmark_args: list[str], strategies: list[str], planner: str,
              baselines: list[str], metric: str, test: str, multiplicity: str, alpha: float,
              provenance: dict, benchmark: dict | None = None) -> dict:
    """The plan of a run (checked): what runs (``benchmark``: the settings its report names, e.g. iterations and
    per_iteration), what is compared and how, and the provenance rows must share."""
    if test not in TESTS:
        raise ProbeMDEError(f"unknown test '{test}' (expected one of {', '.join(TESTS)})")
    if multiplicity not in MULTIPLICITY:
        raise ProbeMDEError(f"unknown multiplicity rule '{multiplicity}' (expected one of {', '.join(MULTIPLICITY)})")
    if not 0 < alpha < 1:
        raise ProbeMDEError(f"alpha must lie in (0, 1), got {alpha}")
    for name in [planner, *baselines]:
        if name not in strategies:
            raise ProbeMDEError(f"'{name}' is compared but not benchmarked (strategies: {', '.join(strategies)})")
    if not baselines or planner in baselines:
        raise ProbeMDEError("name at least one baseline other than the planner")
    return {"format": 1, "created": _now(), "seeds": [int(seeds[0]), int(seeds[1])],
            "benchmark_args": list(benchmark_args), "benchmark": json_clean(benchmark or {}),
            "strategies": list(strategies), "planner": planner,
            "baselines": list(baselines), "metric": metric, "test": test, "multiplicity": multiplicity,
            "alpha": float(alpha),
            "decision": decision_text(planner, baselines, metric, test, multiplicity, alpha),
            "provenance": {k: provenance.get(k) for k in (*DECIDING, "commit", "dirty", "host", "engine")}}


def write_plan(out: Path, plan: dict) -> Path:
    """Write ``out``/plan.json into a new or empty directory; ProbeMDEError if it holds a run or anything else."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ProbeMDEError(f"{out} exists and is not an empty directory: a plan starts a new run directory")
    out.mkdir(parents=True, exist_ok=True)
    path = out / PLAN_FILE
    path.write_text(json.dumps(plan, indent=1) + "\n", encoding="utf-8")
    return path


def read_plan(out: Path) -> dict:
    """The plan of the run in ``out``; ProbeMDEError if there is none or it is not a plan."""
    path = Path(out) / PLAN_FILE
    if not path.is_file():
        raise ProbeMDEError(f"no run in {out} (no {PLAN_FILE}; start one with `probemde run plan`)")
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProbeMDEError(f"{path} is not a readable plan: {e}") from None
    missing = [k for k in ("seeds", "benchmark_args", "strategies", "planner", "baselines", "test", "provenance")
               if k not in plan]
    if missing:
        raise ProbeMDEError(f"{path} is not a plan (no '{missing[0]}')")
    return plan


def plan_hash(out: Path) -> str:
    """sha256 of plan.json's bytes: every row names the plan it was run for."""
    return hashlib.sha256((Path(out) / PLAN_FILE).read_bytes()).hexdigest()


def _run_to_json(run: StrategyRun) -> dict:
    return json_clean({k: getattr(run, k) for k in _RUN_FIELDS})


def scene_rows(scene: SceneResult, plan_sha: str, provenance: dict) -> list[dict]:
    """One row per strategy of a finished scene (no_sparse's too), each with the provenance it ran with."""
    common = {"seed": int(scene.seed), "plan": plan_sha, "render_s": float(scene.render_s), "finished": _now(),
              "provenance": provenance}
    rows = [{**common, "strategy": name, "run": _run_to_json(run)} for name, run in scene.runs.items()]
    if scene.no_sparse is not None:
        rows.append({**common, "strategy": NO_SPARSE,
                     "run": json_clean({"metrics": [scene.no_sparse], "seconds": scene.no_sparse_s})})
    return rows


def append_scene(out: Path, rows: list[dict]) -> None:
    """Append a scene's rows in one write, flushed to disk before the next scene."""
    text = "".join(json.dumps(r, separators=(",", ":"), allow_nan=True) + "\n" for r in rows)
    with open(Path(out) / ROWS_FILE, "a", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


def read_rows(out: Path) -> list[dict]:
    """Every complete row of the run in ``out`` (a torn last line left out), in the order written."""
    path = Path(out) / ROWS_FILE
    if not path.exists():
        return []
    rows = []
    for line in path.read_bytes().split(b"\n"):
        try:
            rows.append(json.loads(line))
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue                                        # the torn end of a killed write, or an empty line
    return rows


def cut_torn_tail(out: Path, strategies: list[str]) -> int:
    """Cut rows.jsonl after the last scene all of whose ``strategies`` rows are there (a killed run's torn
    scene); the number of bytes cut."""
    path = Path(out) / ROWS_FILE
    if not path.exists():
        return 0
    data = path.read_bytes()
    want, seen, keep, pos = set(strategies), {}, 0, 0
    for line in data.split(b"\n")[:-1] if data.endswith(b"\n") else data.split(b"\n"):
        end = pos + len(line) + 1
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            break
        got = seen.setdefault(row.get("seed"), set())
        got.add(row.get("strategy"))
        if got >= want:
            keep = end
        pos = end
    cut = len(data) - min(keep, len(data))
    if cut:
        with open(path, "r+b") as fh:
            fh.truncate(keep)
    return cut


def finished_seeds(rows: Iterable[dict], strategies: list[str]) -> set[int]:
    """The seeds whose rows cover every one of ``strategies``."""
    seen: dict[int, set] = {}
    for r in rows:
        seen.setdefault(int(r["seed"]), set()).add(r["strategy"])
    return {s for s, got in seen.items() if got >= set(strategies)}


def check_rows(plan: dict, plan_sha: str, rows: list[dict]) -> None:
    """ProbeMDEError unless every row belongs to the plan (its seeds, strategies and plan file) and was made with
    its provenance, and no (scene, strategy) repeats; the message names the rows and what differs."""
    expected = plan["provenance"]
    lo, hi = plan["seeds"]
    seen: set = set()
    bad: dict[str, list[int]] = {}
    for r in rows:
        key = (int(r["seed"]), r["strategy"])
        if key in seen:
            raise ProbeMDEError(f"scene {key[0]} has two rows for {key[1]}: the run directory was written twice")
        seen.add(key)
        if not lo <= key[0] < hi or r["strategy"] not in plan["strategies"]:
            raise ProbeMDEError(f"a row of scene {key[0]}, {r['strategy']}, is not in the plan")
        if r.get("plan") != plan_sha:
            bad.setdefault("plan", []).append(key[0])
        for field in differences(expected, r.get("provenance", {})):
            bad.setdefault(field, []).append(key[0])
    if bad:
        what = "; ".join(f"{field} differs in {len(set(s))} scene(s) ({_seed_list(s)})" + _diff(field, expected, rows, s)
                         for field, s in bad.items())
        raise ProbeMDEError(f"rows were made otherwise than the plan says: {what}; such rows are not one "
                            "configuration (move them out, or start another run)")


def _seed_list(seeds: list[int]) -> str:
    u = sorted(set(seeds))
    return ", ".join(map(str, u[:4])) + (", ..." if len(u) > 4 else "")


def _diff(field: str, expected: dict, rows: list[dict], seeds: list[int]) -> str:
    if field == "plan":
        return ": plan.json changed after they were written"
    found = next(r.get("provenance", {}).get(field) for r in rows if int(r["seed"]) == seeds[0])
    short = (lambda v: v[:12] if isinstance(v, str) else v)
    return f": the plan's {short(expected.get(field))}, the rows' {short(found)}"


def result_from_rows(plan: dict, rows: list[dict], config: dict | None = None) -> BenchmarkResult:
    """The finished scenes' rows as a BenchmarkResult (seed order), for the benchmark's own report."""
    strategies = list(plan["strategies"])
    done = sorted(finished_seeds(rows, strategies))
    by = {(int(r["seed"]), r["strategy"]): r for r in rows}
    scenes = []
    for seed in done:
        runs = {}
        for name in (s for s in strategies if s != NO_SPARSE):
            run = dict(by[(seed, name)]["run"])
            run["pixels"] = [np.asarray(p, dtype=np.int64).reshape(-1, 2) for p in run.get("pixels", [])]
            run["sparse_points"] = np.asarray(run.get("sparse_points", []), dtype=np.float64).reshape(-1, 3)
            run["uncertainty"] = [{**u, "coverage": {float(k): v for k, v in u.get("coverage", {}).items()}}
                                  for u in run.get("uncertainty", [])]          # JSON's keys are strings
            runs[name] = StrategyRun(**{k: v for k, v in run.items() if k in _RUN_FIELDS})
        scene = SceneResult(seed=seed, runs=runs, render_s=float(by[(seed, strategies[0])].get("render_s", 0.0)))
        if NO_SPARSE in strategies:
            ns = by[(seed, NO_SPARSE)]["run"]
            scene.no_sparse, scene.no_sparse_s = ns["metrics"][0], ns.get("seconds")
        scenes.append(scene)
    return BenchmarkResult(config={**(config or {}), "seeds": [done[0], done[-1] + 1] if done else [],
                                   "scenes": len(done), "strategies": strategies},
                           strategies=strategies, scenes=scenes)


def _adjust(p: list[float], rule: str) -> list[float]:
    """p-values adjusted over the comparisons by ``rule`` (Holm's step-down, Bonferroni, or none)."""
    p = np.asarray(p, dtype=np.float64)
    if rule == "none" or len(p) < 2:
        return p.tolist()
    if rule == "bonferroni":
        return np.minimum(1.0, p * len(p)).tolist()
    order = np.argsort(p)
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()


def decide(plan: dict, result: BenchmarkResult) -> list[dict]:
    """The plan's test of its planner against each baseline after the budget: means, the paired difference, the
    p-value and its adjusted value, and the verdict (beats / loses / ties) by the plan's rule."""
    metric, planner = plan.get("metric", "abs_rel"), plan["planner"]
    ours = np.array([run[-1][metric] for run in result.per_scene(planner)], dtype=np.float64)
    out = []
    for name in plan["baselines"]:
        theirs = np.array([run[-1][metric] for run in result.per_scene(name)], dtype=np.float64)
        pair = paired(theirs, ours)                      # ours − theirs, its 95 % CI and the t-test p
        p = pair["p"]
        if plan["test"] == "wilcoxon" and np.isfinite(p):
            p = float(stats.wilcoxon(ours, theirs).pvalue)
        out.append({"baseline": name, "planner_mean": pair["b"], "baseline_mean": pair["a"], "diff": pair["diff"],
                    "ci95": pair["ci95"], "p": p})
    for row, q in zip(out, _adjust([r["p"] if np.isfinite(r["p"]) else 1.0 for r in out], plan["multiplicity"])):
        row["p_adjusted"] = q
        significant = q < float(plan["alpha"])
        row["verdict"] = ("beats" if row["diff"] < 0 else "loses to") if significant else "ties"
    return out


def status(out: Path) -> str:
    """One line: how many of the plan's scenes are finished, without reading their results."""
    plan = read_plan(out)
    lo, hi = plan["seeds"]
    done = finished_seeds(read_rows(out), plan["strategies"])
    left = [s for s in range(lo, hi) if s not in done]
    return (f"{len(done)} of {hi - lo} scenes finished in {out} (seeds {lo}:{hi}, planned "
            f"{plan.get('created') or 'at a time not recorded'})" + (f"; next: {left[0]}" if left else ""))
