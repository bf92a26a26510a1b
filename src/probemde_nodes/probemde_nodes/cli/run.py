r"""`probemde run`: a benchmark in a run directory, planned before its first row, resumable on any machine or
engine, and reported only from rows that the plan's code, configs, weights and numerics made.

``plan`` checks the benchmark's arguments, loads the ensemble once and writes DIR/plan.json: the seeds, the
arguments, the planner and its baselines, the paired test, the multiplicity rule and the decision rule, and the
provenance (content hashes of the code, config/ and the weights, the precision and the numerics of this machine).
Commit it before the first row to pre-register the run. ``go`` benchmarks the scenes that have no rows yet, here
or on a Ray cluster, and appends each scene's rows with the provenance of the process that ran it; stopped, it
goes on where it stopped. ``status`` counts finished scenes without reading their results. ``report`` refuses
rows that differ from the plan and names what differs, then prints the plan's test and decision, and the
benchmark's tables.

    probemde run plan runs/block --seeds 201450:201950 --planner lookahead \
        --baselines spaced_random,farthest_point -- --probe arm --retries 2 \
        --strategies spaced_random,farthest_point,lookahead
    probemde run go runs/block --jobs 2                   # or --engine ray [--address HOST:PORT]
    probemde run status runs/block
    probemde run report runs/block --markdown runs/block/report.md
"""
from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

from probemde_core.errors import ProbeMDEError

from .common import add_engine_choice, positive_int, probability, progress, seed_range

_DOC = __doc__.split("\n\n")
#: --help: what the command is and does, then the docstring's examples
DESCRIPTION = (_DOC[0].split(": ", 1)[1].replace("`", "") + "\n\n" + _DOC[1].replace("``", ""))
EPILOG = "examples:\n" + _DOC[2].rstrip()
#: benchmark options that are the run's to set, not the plan's arguments
RUN_OWNED = ("--seeds", "--json", "--markdown", "--figure", "--figure-seed", "--figure-strategy", "--plots",
             "--jobs", "--engine", "--address")


def register(sub) -> None:
    """Add `probemde run` and its actions plan, go, status and report to the command line."""
    p = sub.add_parser("run", help="plan, run, count or report a benchmark in a run directory",
                       description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = actions.add_parser("plan", help="write the plan of a new run (arguments after -- go to the benchmark)",
                           usage="probemde run plan DIR --seeds A:B --planner P --baselines B1,B2 [options] "
                                 "[-- BENCHMARK_ARGS]",
                           description="Check the benchmark's arguments (after --: `probemde benchmark` options, "
                                       "not " + ", ".join(RUN_OWNED) + "), load the ensemble, and write "
                                       "DIR/plan.json into a new (or empty) DIR: seeds, arguments, the comparison "
                                       "and its test, and the provenance every row must share. Nothing is "
                                       "benchmarked.")
    q.add_argument("out", type=Path, metavar="DIR", help="the new run directory")
    q.add_argument("--seeds", type=seed_range, required=True, metavar="A:B", help="the run's seeds A:B (B excluded)")
    q.add_argument("--planner", required=True, help="the strategy the run tests")
    q.add_argument("--baselines", required=True, metavar="LIST",
                   help="comma-separated strategies it is compared with")
    q.add_argument("--metric", default="abs_rel", help="the metric the decision rests on, after the budget "
                                                       "(default %(default)s; lower is better)")
    q.add_argument("--test", choices=("t", "wilcoxon"), default="t",
                   help="the paired test over scenes: Student's t or Wilcoxon signed-rank (default %(default)s)")
    q.add_argument("--multiplicity", choices=("holm", "bonferroni", "none"), default="holm",
                   help="the correction over the baselines (default %(default)s)")
    q.add_argument("--alpha", type=probability, default=0.05, help="significance level (default %(default)s)")
    q.set_defaults(func=plan, passthrough=[])
    g = actions.add_parser("go", help="benchmark the scenes without rows, appending theirs",
                           description="Benchmark the plan's scenes that have no rows yet and append each scene's "
                                       "rows as it finishes. Refused when this machine's code, configs, weights or "
                                       "numerics differ from the plan's (the message says which).")
    g.add_argument("out", type=Path, metavar="DIR", help="the run directory (holding plan.json)")
    g.add_argument("--jobs", metavar="N", type=positive_int, default=None,
                   help="scenes at once, one process and torch thread each (default: 1 locally, one per CPU of a "
                        "Ray cluster)")
    add_engine_choice(g)
    g.set_defaults(func=go)
    s = actions.add_parser("status", help="how many scenes are finished (their results are not read)",
                           description="Count the plan's finished scenes and name the next one, without reading "
                                       "any result.")
    s.add_argument("out", type=Path, metavar="DIR", help="the run directory")
    s.set_defaults(func=status)
    r = actions.add_parser("report", help="the plan's test over the finished scenes, then the benchmark's tables",
                           description="Refuse rows that differ from the plan (code, configs, weights, precision, "
                                       "numerics, plan file; duplicates), then print the plan's decision rule and "
                                       "its result over every finished scene, and the benchmark's tables.")
    r.add_argument("out", type=Path, metavar="DIR", help="the run directory")
    r.add_argument("--markdown", type=Path, default=None, metavar="PATH", help="also write the report there")
    r.add_argument("--json", type=Path, default=None, metavar="PATH",
                   help="write the benchmark JSON of the finished scenes (as `probemde benchmark --json`)")
    r.add_argument("--figures", type=Path, default=None, metavar="DIR",
                   help="write metrics_vs_probes.png (and, for arm runs, metrics_vs_seconds.png) there")
    r.set_defaults(func=report)


class _Refusing(argparse.ArgumentParser):
    """The benchmark's parser for a plan's arguments: a bad one is a ProbeMDEError (one line), not an exit."""

    def error(self, message: str):
        raise ProbeMDEError(f"benchmark arguments after --: {message}")


class _Capture:
    """Stands in for the subparsers of `probemde`: keeps the parser `benchmark.register` adds."""

    def add_parser(self, name: str, **options) -> argparse.ArgumentParser:
        options.pop("help", None)
        self.parser = _Refusing(prog=f"probemde {name}", add_help=False, **options)
        return self.parser


def _setup(benchmark_args: list[str], seeds: tuple[int, int]) -> dict:
    """``benchmark.setup`` of a plan's benchmark arguments over ``seeds``: the loaded ensemble and the rest."""
    from . import benchmark

    owned = [a for a in benchmark_args if a.split("=")[0] in RUN_OWNED]
    if owned:
        raise ProbeMDEError(f"{owned[0].split('=')[0]} is the run's to set, not a benchmark argument after --")
    capture = _Capture()
    benchmark.register(capture)
    args = capture.parser.parse_args(list(benchmark_args))
    args.seeds = seeds
    return benchmark.setup(args)


def _here(options: dict, engine: str | None) -> dict:
    from probemde_core.evaluation.provenance import provenance

    ens = options["ensemble"]
    return provenance(ens.config.get("directory"), ens.precision, str(getattr(ens, "device", "cpu")), engine)


def _config(options: dict) -> dict:
    """The benchmark JSON's config of the planned run, without its seeds (the plan's) and how it ran."""
    from probemde_core.evaluation.benchmark import benchmark_config

    keys = ("iterations", "per_iteration", "strategies", "planner_config", "world", "split", "generator_seed",
            "retries", "min_gain_m2_per_s", "extra_config")
    config = benchmark_config(options["ensemble"], [], **{k: options[k] for k in keys})
    return {k: v for k, v in config.items() if k not in ("seeds", "scenes")}


def plan(args: argparse.Namespace) -> int:
    from probemde_core.evaluation import run_dir

    baselines = [b.strip() for b in args.baselines.split(",") if b.strip()]
    options = _setup(args.passthrough, args.seeds)
    doc = run_dir.make_plan(args.seeds, list(args.passthrough), options["strategies"], args.planner, baselines,
                            args.metric, args.test, args.multiplicity, args.alpha, _here(options, None),
                            benchmark=_config(options))
    path = run_dir.write_plan(args.out, doc)
    print(f"plan written to {path}: seeds {args.seeds[0]}:{args.seeds[1]}, {', '.join(options['strategies'])}\n"
          f"decision rule: {doc['decision']}\n"
          f"commit it before the first row, then: probemde run go {args.out}")
    return 0


def go(args: argparse.Namespace) -> int:
    from probemde_core.engine import check_engine
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.evaluation import run_dir
    from probemde_core.evaluation.provenance import differences, worker_provenance

    check_engine(args.engine, args.address)
    doc = run_dir.read_plan(args.out)
    sha = run_dir.plan_hash(args.out)
    cut = run_dir.cut_torn_tail(args.out, doc["strategies"])
    if cut:
        print(f"cut {cut} bytes of a scene the last run left unfinished", file=sys.stderr)
    done = run_dir.finished_seeds(run_dir.read_rows(args.out), doc["strategies"])
    lo, hi = doc["seeds"]
    todo = [s for s in range(lo, hi) if s not in done]
    if not todo:
        print(f"all {hi - lo} scenes of {args.out} are finished")
        return 0
    options = _setup(doc["benchmark_args"], (todo[0], todo[-1] + 1))
    here = _here(options, args.engine)
    differ = differences(doc["provenance"], here)
    if differ:
        raise ProbeMDEError(f"this machine's {', '.join(differ)} differ from the plan's: its rows would not be "
                            f"the planned configuration ({_explain(differ, doc['provenance'], here)})")
    count = [0]

    def append(scene) -> None:
        run_dir.append_scene(args.out, run_dir.scene_rows(scene, sha, scene.provenance))
        count[0] += 1

    ens = options["ensemble"]
    options.update(seeds=todo, jobs=args.jobs, engine=args.engine, address=args.address, on_scene=append,
                   keep_arrays_for=[], progress=lambda it: progress(it, total=len(todo), desc="run", unit="scene"),
                   provenance=partial(worker_provenance, here["weights"], ens.precision,
                                      str(getattr(ens, "device", "cpu")), args.engine))
    bm.run_benchmark(**options)
    print(f"{count[0]} scenes appended to {args.out / run_dir.ROWS_FILE}; {run_dir.status(args.out)}")
    return 0


def _explain(fields: list[str], plan: dict, here: dict) -> str:
    short = (lambda v: v[:12] if isinstance(v, str) else v)
    return "; ".join(f"{f}: plan {short(plan.get(f))}, here {short(here.get(f))}" for f in fields)


def status(args: argparse.Namespace) -> int:
    from probemde_core.evaluation import run_dir

    print(run_dir.status(args.out))
    return 0


def report(args: argparse.Namespace) -> int:
    from probemde_core.evaluation import run_dir
    from probemde_core.evaluation.benchmark_report import markdown_report
    from probemde_core.io_utils import atomic_write, write_json

    doc = run_dir.read_plan(args.out)
    rows = run_dir.read_rows(args.out)
    run_dir.check_rows(doc, run_dir.plan_hash(args.out), rows)
    result = run_dir.result_from_rows(doc, rows, config={"benchmark_args": doc["benchmark_args"],
                                                         **doc.get("benchmark", {})})
    if not result.scenes:
        raise ProbeMDEError(f"no finished scene in {args.out} yet ({run_dir.status(args.out)})")
    lo, hi = doc["seeds"]
    lines = [f"{len(result.scenes)} of {hi - lo} planned scenes of {args.out} (seeds {lo}:{hi}).",
             f"Decision rule (planned {doc.get('created') or 'when: not recorded'}): {doc['decision']}.", "",
             f"| baseline | {doc['metric']} baseline | {doc['planner']} | difference (95 % CI) | p | adjusted p "
             "| verdict |", "|---|---:|---:|---:|---:|---:|---|"]
    for d in run_dir.decide(doc, result):
        lines.append(f"| {d['baseline']} | {d['baseline_mean']:.4f} | {d['planner_mean']:.4f} | "
                     f"{d['diff']:+.4f} ± {d['ci95']:.4f} | {d['p']:.3g} | {d['p_adjusted']:.3g} | "
                     f"{doc['planner']} {d['verdict']} {d['baseline']} |")
    bench = result.to_json()
    text = "\n".join(lines) + "\n\n" + markdown_report(bench)
    print(text)
    if args.markdown is not None:
        atomic_write(args.markdown, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    if args.json is not None:
        write_json(args.json, bench)
    if args.figures is not None:
        from probemde_core.evaluation.benchmark_figures import plot_metrics_vs_probes, plot_metrics_vs_seconds
        args.figures.mkdir(parents=True, exist_ok=True)
        plot_metrics_vs_probes(bench, args.figures / "metrics_vs_probes.png")
        if bench["probing_seconds"]:
            plot_metrics_vs_seconds({"run": bench}, args.figures / "metrics_vs_seconds.png")
    return 0

