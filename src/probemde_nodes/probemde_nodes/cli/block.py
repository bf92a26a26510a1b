r"""`probemde block`: a large test block run in chunks that survive a stop, then reported as one paired comparison.

``run`` benchmarks the seeds A:B chunk by chunk (``probemde benchmark ... --json DIR/chunk_A_B.json``, the
arguments after ``--`` passed on); a chunk whose JSON exists is skipped, so a killed run (or the next session)
goes on where it stopped, and only at the commit's code and configs (DIR/block.json records the plan).
``status`` counts the finished chunks without reading their results (a pre-registered block is not looked at
before it is complete); ``report`` joins the chunks' per-scene results, checks they were run alike, and prints the
planner against each baseline over all scenes, then every strategy; ``--figures DIR`` draws AbsRel and RMSE
against probes and against seconds.

    probemde block run --seeds 200880:201350 --chunk 10 --out runs/block470 -- --probe arm --retries 2 \
        --strategies spaced_random,farthest_point,lookahead --jobs 2
    probemde block status runs/block470
    probemde block report runs/block470 --planner lookahead --baselines spaced_random,farthest_point \
        --figures docs/figures/block470
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from probemde_core.errors import ProbeMDEError

from .common import positive_int, seed_range

_DOC = __doc__.split("\n\n")
#: --help: what the command is and does, then the docstring's examples
DESCRIPTION = ("A large test block run in chunks that survive a stop, then reported as one paired comparison.\n\n"
               + _DOC[1].replace("``", ""))
EPILOG = "examples:\n" + _DOC[2].rstrip()


def register(sub) -> None:
    """Add `probemde block` and its actions run, status and report to the command line."""
    p = sub.add_parser("block", help="run, count or report a pre-registered test block",
                       description=DESCRIPTION, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    r = actions.add_parser(
        "run", help="benchmark the block chunk by chunk (arguments after -- go to the benchmark)",
        description="Benchmark the seeds A:B in chunks of --chunk scenes, each `probemde benchmark --seeds a:b "
                    "BENCHMARK_ARGS --json DIR/chunk_a_b.json`; a finished chunk is skipped, so a stopped run goes "
                    "on where it stopped. The first run records the plan and the commit in DIR/block.json (src/ "
                    "and config/ must be committed); a later one refuses another plan or changed code or configs.")
    r.add_argument("--seeds", type=seed_range, required=True, metavar="A:B", help="the block's seeds A:B (B excluded)")
    r.add_argument("--chunk", type=positive_int, default=10, help="scenes per chunk (default %(default)s)")
    r.add_argument("--out", type=Path, required=True, metavar="DIR", help="directory of the chunks' JSON files")
    r.add_argument("benchmark_args", nargs="*", metavar="-- BENCHMARK_ARGS",
                   help="after --: the `probemde benchmark` options of every chunk (not --seeds or --json)")
    r.set_defaults(func=run)
    s = actions.add_parser("status", help="how many chunks are finished (their results are not read)",
                           description="Count the finished chunks of the block in DIR and name the next one, "
                                       "without reading any chunk's results.")
    s.add_argument("out", type=Path, metavar="DIR", help="the block's directory (holding block.json)")
    s.set_defaults(func=status)
    q = actions.add_parser(
        "report", help="the paired comparison over every finished chunk",
        description="Join the finished chunks (refused unless run with the same settings) and print the planner "
                    "against each baseline over all scenes (mean AbsRel and RMSE after the budget, the paired "
                    "difference, its 95 % CI and t-test p; for AbsRel also the Wilcoxon signed-rank p), then per "
                    "strategy AbsRel and RMSE at 0 probes and after the budget, attempts, successful contacts and "
                    "simulated probing seconds.")
    q.add_argument("out", type=Path, metavar="DIR", help="the block's directory")
    q.add_argument("--planner", default="lookahead", help="the strategy compared (default %(default)s)")
    q.add_argument("--baselines", default="spaced_random,farthest_point",
                   help="comma-separated strategies it is compared with (default %(default)s)")
    q.add_argument("--figures", type=Path, default=None, metavar="DIR",
                   help="write metrics_vs_probes.png (and, for arm runs, metrics_vs_seconds.png) there")
    q.set_defaults(func=report)


def _git(root: Path, *cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *cmd], cwd=root, capture_output=True, text=True)


def checkout_root() -> Path:
    """The git checkout this code runs from (a block is tied to its commit); ProbeMDEError outside one."""
    try:
        done = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=Path(__file__).resolve().parent,
                              capture_output=True, text=True)
    except OSError:
        raise ProbeMDEError("a block runs from a git checkout, and git was not found") from None
    if done.returncode != 0:
        raise ProbeMDEError("a block runs from a git checkout of ProbeMDE: this installation is not one")
    return Path(done.stdout.strip())


def check_plan(out: Path, plan: dict) -> None:
    """Write the block's plan (seeds, chunk size, benchmark arguments, commit) on the first run; on a later one,
    ProbeMDEError unless the plan is the same and the code and configs (src/, config/) are the commit's."""
    path = out / "block.json"
    if not path.exists():
        root = checkout_root()
        if _git(root, "diff", "--quiet", "HEAD", "--", "src", "config").returncode != 0:
            raise ProbeMDEError("src/ or config/ differ from the commit: commit them before starting a block")
        path.write_text(json.dumps({**plan, "commit": _git(root, "rev-parse", "HEAD").stdout.strip()}, indent=1))
        return
    known = json.loads(path.read_text())
    if {k: known.get(k) for k in plan} != plan:
        raise ProbeMDEError(f"{out} holds a block planned as {known}; this run asks for {plan}")
    if _git(checkout_root(), "diff", "--quiet", known["commit"], "--", "src", "config").returncode != 0:
        raise ProbeMDEError(f"src/ or config/ changed since the block's commit {known['commit'][:7]}: "
                            "its chunks would not be one configuration")


def run(args: argparse.Namespace) -> int:
    from probemde_core.evaluation.block import chunk_paths

    lo, hi = args.seeds
    passed = list(args.benchmark_args)
    given = [a for a in passed if a.split("=")[0] in ("--seeds", "--json")]
    if given:
        raise ProbeMDEError(f"{given[0].split('=')[0]} is the block's to set, not a benchmark argument after --")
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
            raise ProbeMDEError(f"chunk {a}:{b} failed (exit {done.returncode}): {' '.join(cmd)}")
        tmp.rename(path)                          # only a finished chunk carries the final name
    print(f"all {len(chunks)} chunks of {lo}:{hi} in {args.out}")
    return 0


def status(args: argparse.Namespace) -> int:
    from probemde_core.evaluation.block import status as block_status

    print(block_status(args.out))
    return 0


def report(args: argparse.Namespace) -> int:
    from probemde_core.evaluation.block import merged, report as block_report

    doc = merged(args.out)
    print(block_report(doc, str(args.out), args.planner, [b for b in args.baselines.split(",") if b]))
    if args.figures is not None:
        from probemde_core.evaluation.benchmark_figures import plot_metrics_vs_probes, plot_metrics_vs_seconds
        args.figures.mkdir(parents=True, exist_ok=True)
        plot_metrics_vs_probes(doc, args.figures / "metrics_vs_probes.png")
        if doc["probing_seconds"]:
            plot_metrics_vs_seconds({"block": doc}, args.figures / "metrics_vs_seconds.png")
        print(f"\nfigures in {args.figures}")
    print(f"\nreproduce: probemde block report {args.out} --planner {args.planner} --baselines {args.baselines}"
          + (f" --figures {args.figures}" if args.figures is not None else ""))
    return 0
