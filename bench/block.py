"""A large test block run in chunks that survive a stop, then reported as one paired comparison.

``run`` benchmarks the seeds A:B chunk by chunk (``probemde benchmark ... --json DIR/chunk_A_B.json``, the
arguments after ``--`` passed on); a chunk whose JSON exists is skipped, so a killed run (or the next session)
goes on where it stopped, and only at the commit's code and configs (DIR/block.json records the plan).
``status`` counts the finished chunks without reading their results (a pre-registered block is not looked at
before it is complete); ``report`` joins the chunks' per-scene results, checks they were run alike, and prints the
planner against each baseline over all scenes: mean AbsRel and RMSE after the budget, the paired difference, its
95 % CI and t-test p.

    python -m bench.block run --seeds 200880:201350 --chunk 10 --out runs/block470 -- --probe arm --retries 2 \
        --strategies spaced_random,farthest_point,lookahead --jobs 2
    python -m bench.block status runs/block470
    python -m bench.block report runs/block470 --planner lookahead --baselines spaced_random,farthest_point
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench.compare_runs import end_values, paired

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


def joined(out: Path) -> tuple[dict, dict[str, dict[str, np.ndarray]]]:
    """The block's config (from its first chunk) and, per strategy and measure, the per-scene values in seed
    order; SystemExit if there are no chunks or they were run with different settings."""
    docs = [json.loads(p.read_text()) for p in sorted(out.glob("chunk_*_*.json"), key=lambda p: int(
        p.stem.split("_")[1])) if not p.name.endswith(".partial.json")]
    if not docs:
        raise SystemExit(f"error: no finished chunk in {out}")
    first = {k: v for k, v in docs[0]["config"].items() if k not in PER_CHUNK}
    for d in docs[1:]:
        if {k: v for k, v in d["config"].items() if k not in PER_CHUNK} != first:
            raise SystemExit(f"error: the chunks in {out} were not run with the same settings")
    values: dict[str, dict[str, np.ndarray]] = {}
    for s in docs[0]["per_scene"]:
        values[s] = {k: np.concatenate([end_values(d, s, k) for d in docs]) for k in ("abs_rel", "rmse")}
        values[s]["seeds"] = np.concatenate([d["per_scene"][s]["seeds"] for d in docs])
    return first, values


def report(args: argparse.Namespace) -> int:
    config, values = joined(args.out)
    if args.planner not in values:
        raise SystemExit(f"error: no strategy '{args.planner}' in the block (it has {', '.join(values)})")
    ours = values[args.planner]
    print(f"{len(ours['seeds'])} scenes ({int(ours['seeds'].min())}–{int(ours['seeds'].max())}) of {args.out}, "
          f"touch {config.get('touch')}, ensemble {config.get('ensemble')}; {args.planner} minus each baseline "
          "after the budget, paired per scene:")
    print("| baseline | AbsRel | planner | difference (95 % CI) | p | relative | RMSE mm | planner | difference | p |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in [b for b in args.baselines.split(",") if b]:
        if name not in values or not np.array_equal(values[name]["seeds"], ours["seeds"]):
            raise SystemExit(f"error: baseline '{name}' is not in every chunk of the block")
        a, r = paired(values[name]["abs_rel"], ours["abs_rel"]), paired(values[name]["rmse"], ours["rmse"])
        print(f"| {name} | {a['a']:.4f} | {a['b']:.4f} | {a['diff']:+.4f} ± {a['ci95']:.4f} | {a['p']:.3g} "
              f"| {100 * a['rel']:+.1f} % | {1e3 * r['a']:.3f} | {1e3 * r['b']:.3f} | {1e3 * r['diff']:+.3f} "
              f"| {r['p']:.3g} |")
    print(f"reproduce: python -m bench.block report {args.out} --planner {args.planner} --baselines {args.baselines}")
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
    args = ap.parse_args(argv)
    if args.command == "run" and args.chunk < 1:
        ap.error("--chunk must be at least 1")
    return {"run": lambda: run(args, passed), "status": lambda: status(args), "report": lambda: report(args)}[
        args.command]()


if __name__ == "__main__":
    raise SystemExit(main())
