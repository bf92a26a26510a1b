"""A large test block benchmarked in chunks that survive a stop, joined and reported as one paired comparison
(``probemde block``): the chunk files, their merge into one benchmark JSON, and the report's text.

A chunk is ``DIR/chunk_A_B.json`` (``probemde benchmark --json`` over seeds A:B); one cut short is
``chunk_A_B.partial.json`` and counts as not done. ``DIR/block.json`` records the block's plan and commit.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import stats

from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation.paired_runs import end_values, paired
from probemde_core.evaluation.stats import mean_ci95, summarise_runs

#: config keys that may differ between the chunks of one block
PER_CHUNK = ("seeds", "scenes", "jobs")
#: the block's plan, beside its chunks
PLAN_FILE = "block.json"


def chunk_paths(out: Path, lo: int, hi: int, size: int) -> list[tuple[int, int, Path]]:
    """(first seed, end seed, finished JSON path) of every chunk of ``size`` scenes of the seeds lo:hi."""
    return [(a, min(a + size, hi), out / f"chunk_{a}_{min(a + size, hi)}.json") for a in range(lo, hi, size)]


def read_plan(out: Path) -> dict:
    """The plan in ``out``/block.json (seeds, chunk, benchmark_args, commit); ProbeMDEError if there is none."""
    path = out / PLAN_FILE
    if not path.exists():
        raise ProbeMDEError(f"no block in {out} (no {PLAN_FILE})")
    return json.loads(path.read_text())


def status(out: Path) -> str:
    """One line: how many chunks of the block in ``out`` are finished, and the next one; the chunks' results are
    not read (a pre-registered block is not looked at before it is complete)."""
    plan = read_plan(out)
    chunks = chunk_paths(out, *plan["seeds"], plan["chunk"])
    done = [(a, b) for a, b, p in chunks if p.exists()]
    return (f"{len(done)} of {len(chunks)} chunks finished in {out} (seeds {plan['seeds'][0]}:{plan['seeds'][1]}, "
            f"commit {plan['commit'][:7]})" + (f"; next: {next(f'{a}:{b}' for a, b, p in chunks if not p.exists())}"
                                               if len(done) < len(chunks) else ""))


def merged(out: Path) -> dict:
    """The block's chunks as one benchmark JSON: its config (seeds and scenes of the whole block), ``per_scene``
    in seed order, and the ``results`` and ``probing_seconds`` summaries over every scene; ProbeMDEError if there
    are no chunks or they were run with different settings."""
    docs = [json.loads(p.read_text()) for p in sorted(out.glob("chunk_*_*.json"), key=lambda p: int(
        p.stem.split("_")[1])) if not p.name.endswith(".partial.json")]
    if not docs:
        raise ProbeMDEError(f"no finished chunk in {out}")
    first = {k: v for k, v in docs[0]["config"].items() if k not in PER_CHUNK}
    for d in docs[1:]:
        if {k: v for k, v in d["config"].items() if k not in PER_CHUNK} != first:
            raise ProbeMDEError(f"the chunks in {out} were not run with the same settings")
    per_scene = {s: {k: [x for d in docs for x in d["per_scene"][s][k]] for k in per
                     if all(k in d["per_scene"][s] for d in docs)} for s, per in docs[0]["per_scene"].items()}
    seeds = next(iter(per_scene.values()))["seeds"]
    step = int(first.get("per_iteration") or 0)
    results = {s: summarise_runs(per["metrics"], [i * step for i in range(len(per["metrics"][0]))])
               for s, per in per_scene.items()}
    seconds = {}
    for s, per in per_scene.items():
        if "probing_s" in per:                  # per iteration, across scenes (as Results.probing_seconds)
            at = [mean_ci95(t) for t in zip(*per["probing_s"])]
            seconds[s] = {"mean": [m for m, _ in at], "ci95": [c for _, c in at]}
    return {"config": {**first, "seeds": [min(seeds), max(seeds) + 1], "scenes": len(seeds)}, "results": results,
            "probing_seconds": seconds, "per_scene": per_scene}


def joined(out: Path) -> tuple[dict, dict[str, dict[str, np.ndarray]]]:
    """The block's config (from its first chunk) and, per strategy and measure, the per-scene values after the
    budget in seed order (see ``merged``)."""
    return end_of_budget(merged(out))


def end_of_budget(doc: dict) -> tuple[dict, dict[str, dict[str, np.ndarray]]]:
    """``joined`` of a merged block."""
    config = {k: v for k, v in doc["config"].items() if k not in PER_CHUNK}
    values = {s: {**{k: end_values(doc, s, k) for k in ("abs_rel", "rmse")},
                  "seeds": np.asarray(per["seeds"])} for s, per in doc["per_scene"].items()}
    return config, values


def strategy_table(doc: dict) -> str:
    """Markdown, one row per strategy: AbsRel and RMSE (mm) at 0 probes and after the budget (mean, and the
    per-scene change with its 95 % CI), attempts, successful contacts and simulated probing seconds after the
    budget."""
    rows = ["| strategy | AbsRel 0 probes | after budget | per-scene change (95 % CI) | RMSE mm 0 → budget "
            "| attempts | contacts | probing s |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s, per in doc["per_scene"].items():
        start, end = (np.array([run[i]["abs_rel"] for run in per["metrics"]]) for i in (0, -1))
        change, half = mean_ci95(end / start - 1.0)
        ci = f" ± {100 * half:.1f}" if half is not None else ""
        rmse = [1e3 * np.mean([run[i]["rmse"] for run in per["metrics"]]) for i in (0, -1)]
        extra = [f"{np.mean([r[-1] for r in per[k]]):.1f}" if k in per else "–"
                 for k in ("attempts", "contacts", "probing_s")]
        rows.append(f"| {s} | {start.mean():.4f} | {end.mean():.4f} | {100 * change:+.1f}{ci} % "
                    f"| {rmse[0]:.3f} → {rmse[1]:.3f} | " + " | ".join(extra) + " |")
    return "\n".join(rows)


def report(doc: dict, where: str, planner: str, baselines: list[str]) -> str:
    """The block's report: ``planner`` against each baseline over all scenes (mean AbsRel and RMSE after the
    budget, the paired difference, its 95 % CI and t-test p; for AbsRel also the Wilcoxon signed-rank p), then
    ``strategy_table``. ``doc`` is a merged block, ``where`` names it in the first line."""
    config, values = end_of_budget(doc)
    if planner not in values:
        raise ProbeMDEError(f"no strategy '{planner}' in the block (it has {', '.join(values)})")
    ours = values[planner]
    lines = [f"{len(ours['seeds'])} scenes ({int(ours['seeds'].min())}–{int(ours['seeds'].max())}) of {where}, "
             f"touch {config.get('touch')}, ensemble {config.get('ensemble')}; {planner} minus each baseline "
             "after the budget, paired per scene:",
             "| baseline | AbsRel | planner | difference (95 % CI) | p | Wilcoxon p | relative | RMSE mm | planner "
             "| difference | p |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in baselines:
        if name not in values or not np.array_equal(values[name]["seeds"], ours["seeds"]):
            raise ProbeMDEError(f"baseline '{name}' is not in every chunk of the block")
        a, r = paired(values[name]["abs_rel"], ours["abs_rel"]), paired(values[name]["rmse"], ours["rmse"])
        signed_rank = stats.wilcoxon(ours["abs_rel"], values[name]["abs_rel"]).pvalue if np.any(
            ours["abs_rel"] != values[name]["abs_rel"]) else float("nan")
        lines.append(f"| {name} | {a['a']:.4f} | {a['b']:.4f} | {a['diff']:+.4f} ± {a['ci95']:.4f} | {a['p']:.3g} "
                     f"| {signed_rank:.3g} | {100 * a['rel']:+.1f} % | {1e3 * r['a']:.3f} | {1e3 * r['b']:.3f} "
                     f"| {1e3 * r['diff']:+.3f} | {r['p']:.3g} |")
    lines += ["\nEvery strategy over the same scenes (means; attempts, contacts and seconds after the budget):\n",
              strategy_table(doc)]
    return "\n".join(lines)
