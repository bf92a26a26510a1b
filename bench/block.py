"""A large test block run in chunks that survive a stop, then reported as one paired comparison.

``run`` benchmarks the seeds A:B chunk by chunk (``probemde benchmark ... --json DIR/chunk_A_B.json``, the
arguments after ``--`` passed on); a chunk whose JSON exists is skipped, so a killed run (or the next session)
goes on where it stopped, and only at the commit's code and configs (DIR/block.json records the plan).
``status`` counts the finished chunks without reading their results (a pre-registered block is not looked at
before it is complete); ``report`` joins the chunks' per-scene results, checks they were run alike, and prints the
planner against each baseline over all scenes (mean AbsRel and RMSE after the budget, the paired difference, its
95 % CI and t-test p; for AbsRel also the Wilcoxon signed-rank p), then per strategy AbsRel and RMSE at 0 probes
and after the budget, attempts, successful contacts and simulated probing seconds; ``--figures DIR`` draws AbsRel
and RMSE against probes and against seconds.

    python -m bench.block run --seeds 200880:201350 --chunk 10 --out runs/block470 -- --probe arm --retries 2 \
        --strategies spaced_random,farthest_point,lookahead --jobs 2
    python -m bench.block status runs/block470
    python -m bench.block report runs/block470 --planner lookahead --baselines spaced_random,farthest_point \
        --figures docs/figures/block470
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy import stats

from bench.compare_runs import end_values, paired
from probemde_core.evaluation.stats import mean_ci95, summarise_runs

#: config keys that may differ between the chunks of one block
PER_CHUNK = ("seeds", "scenes", "jobs")


def chunk_paths(out: Path, lo: int, hi: int, size: int) -> list[tuple[int, int, Path]]:
    return [(a, min(a + size, hi), out / f"chunk_{a}_{min(a + size, hi)}.json") for a in range(lo, hi, size)]


def _git(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *cmd], cwd=Path(__file__).resolve().parent.parent, capture_output=True, text=True)


def check_plan(out: Path, plan: dict) -> None:
    """Write the block's plan (seeds, chunk size, benchmark arguments, commit) on the first run; on a later one,
    SystemExit unless the plan is the same and the code and configs (src/, config/) are the commit's."""
    path = out / "block.json"
    if not path.exists():
        if _git("diff", "--quiet", "HEAD", "--", "src", "config").returncode != 0:
            raise SystemExit("error: src/ or config/ differ from the commit: commit them before starting a block")
        path.write_text(json.dumps({**plan, "commit": _git("rev-parse", "HEAD").stdout.strip()}, indent=1))
        return
    known = json.loads(path.read_text())
    if {k: known.get(k) for k in plan} != plan:
        raise SystemExit(f"error: {out} holds a block planned as {known}; this run asks for {plan}")
    if _git("diff", "--quiet", known["commit"], "--", "src", "config").returncode != 0:
        raise SystemExit(f"error: src/ or config/ changed since the block's commit {known['commit'][:7]}: "
                         "its chunks would not be one configuration")


def run(args: argparse.Namespace, passed: list[str]) -> int:
    lo, hi = (int(x) for x in args.seeds.split(":"))
    args.out.mkdir(parents=True, exist_ok=True)
    check_plan(args.out, {"seeds": [lo, hi], "chunk": args.chunk, "benchmark_args": passed})
    chunks = chunk_paths(args.out, lo, hi, args.chunk)
    for i, (a, b, path) in enumerate(chunks):
        if path.exists():
            continue
        print(f"chunk {i + 1} of {len(chunks)}: seeds {a}:{b}", flush=True)
        tmp = path.with_suffix(".partial.json")
        cmd = [sys.executable, "-m", "probemde_nodes.cli", "benchmark", "--seeds", f"{a}:{b}", *passed,
               "--json", str(tmp)]
        done = subprocess.run(cmd, stdout=subprocess.DEVNULL)
        if done.returncode != 0:
            print(f"error: chunk {a}:{b} failed (exit {done.returncode}): {' '.join(cmd)}", file=sys.stderr)
            return 1
        tmp.rename(path)                          # only a finished chunk carries the final name
    print(f"all {len(chunks)} chunks of {lo}:{hi} in {args.out}")
    return 0


def status(args: argparse.Namespace) -> int:
    path = args.out / "block.json"
    if not path.exists():
        raise SystemExit(f"error: no block in {args.out} (no block.json)")
    plan = json.loads(path.read_text())
    chunks = chunk_paths(args.out, *plan["seeds"], plan["chunk"])
    done = [(a, b) for a, b, p in chunks if p.exists()]
    print(f"{len(done)} of {len(chunks)} chunks finished in {args.out} (seeds {plan['seeds'][0]}:{plan['seeds'][1]}, "
          f"commit {plan['commit'][:7]})" + (f"; next: {next(f'{a}:{b}' for a, b, p in chunks if not p.exists())}"
                                             if len(done) < len(chunks) else ""))
    return 0


def merged(out: Path) -> dict:
    """The block's chunks as one benchmark JSON: its config (seeds and scenes of the whole block), ``per_scene``
    in seed order, and the ``results`` and ``probing_seconds`` summaries over every scene; SystemExit if there are
    no chunks or they were run with different settings."""
    docs = [json.loads(p.read_text()) for p in sorted(out.glob("chunk_*_*.json"), key=lambda p: int(
        p.stem.split("_")[1])) if not p.name.endswith(".partial.json")]
    if not docs:
        raise SystemExit(f"error: no finished chunk in {out}")
    first = {k: v for k, v in docs[0]["config"].items() if k not in PER_CHUNK}
    for d in docs[1:]:
        if {k: v for k, v in d["config"].items() if k not in PER_CHUNK} != first:
            raise SystemExit(f"error: the chunks in {out} were not run with the same settings")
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
    """Markdown, one row per strategy: AbsRel and RMSE at 0 probes and after the budget (mean, and the per-scene
    change with its 95 % CI), attempts, successful contacts and simulated probing seconds after the budget."""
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


def report(args: argparse.Namespace) -> int:
    doc = merged(args.out)
    config, values = end_of_budget(doc)
    if args.planner not in values:
        raise SystemExit(f"error: no strategy '{args.planner}' in the block (it has {', '.join(values)})")
    ours = values[args.planner]
    print(f"{len(ours['seeds'])} scenes ({int(ours['seeds'].min())}–{int(ours['seeds'].max())}) of {args.out}, "
          f"touch {config.get('touch')}, ensemble {config.get('ensemble')}; {args.planner} minus each baseline "
          "after the budget, paired per scene:")
    print("| baseline | AbsRel | planner | difference (95 % CI) | p | Wilcoxon p | relative | RMSE mm | planner "
          "| difference | p |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in [b for b in args.baselines.split(",") if b]:
        if name not in values or not np.array_equal(values[name]["seeds"], ours["seeds"]):
            raise SystemExit(f"error: baseline '{name}' is not in every chunk of the block")
        a, r = paired(values[name]["abs_rel"], ours["abs_rel"]), paired(values[name]["rmse"], ours["rmse"])
        signed_rank = stats.wilcoxon(ours["abs_rel"], values[name]["abs_rel"]).pvalue if np.any(
            ours["abs_rel"] != values[name]["abs_rel"]) else float("nan")
        print(f"| {name} | {a['a']:.4f} | {a['b']:.4f} | {a['diff']:+.4f} ± {a['ci95']:.4f} | {a['p']:.3g} "
              f"| {signed_rank:.3g} | {100 * a['rel']:+.1f} % | {1e3 * r['a']:.3f} | {1e3 * r['b']:.3f} "
              f"| {1e3 * r['diff']:+.3f} "
              f"| {r['p']:.3g} |")
    print("\nEvery strategy over the same scenes (means; attempts, contacts and seconds after the budget):\n")
    print(strategy_table(doc))
    if args.figures is not None:
        from probemde_core.evaluation.benchmark_figures import plot_metrics_vs_probes, plot_metrics_vs_seconds
        args.figures.mkdir(parents=True, exist_ok=True)
        plot_metrics_vs_probes(doc, args.figures / "metrics_vs_probes.png")
        if doc["probing_seconds"]:
            plot_metrics_vs_seconds({"block": doc}, args.figures / "metrics_vs_seconds.png")
        print(f"\nfigures in {args.figures}")
    print(f"\nreproduce: python -m bench.block report {args.out} --planner {args.planner} --baselines {args.baselines}"
          + (f" --figures {args.figures}" if args.figures is not None else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    passed = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="benchmark the block chunk by chunk (arguments after -- go to the benchmark)")
    r.add_argument("--seeds", required=True, help="the block's seeds A:B")
    r.add_argument("--chunk", type=int, default=10, help="scenes per chunk (default %(default)s)")
    r.add_argument("--out", type=Path, required=True, help="directory of the chunks' JSON files")
    s = sub.add_parser("status", help="how many chunks are finished (their results are not read)")
    s.add_argument("out", type=Path)
    p = sub.add_parser("report", help="the paired comparison over every finished chunk")
    p.add_argument("out", type=Path)
    p.add_argument("--planner", default="lookahead")
    p.add_argument("--baselines", default="spaced_random,farthest_point")
    p.add_argument("--figures", type=Path, default=None, metavar="DIR",
                   help="write metrics_vs_probes.png (and, for arm runs, metrics_vs_seconds.png) there")
    args = ap.parse_args(argv)
    if args.command == "run" and args.chunk < 1:
        ap.error("--chunk must be at least 1")
    return {"run": lambda: run(args, passed), "status": lambda: status(args), "report": lambda: report(args)}[
        args.command]()


if __name__ == "__main__":
    raise SystemExit(main())
