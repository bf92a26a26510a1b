"""`probemde eval`: the paper's metrics from a session bag alone - per iteration against the ground-truth
topic (protocol ``session``), or by the physical-experiment protocol on an exhaustively probed bag."""
from __future__ import annotations

import argparse
from pathlib import Path

from probemde_core.errors import ProbeMDEError
from probemde_core.io_utils import atomic_write, write_json

from .common import non_negative_int, positive_int, progress, seed

#: options that only the exhaustive protocol reads (None = not given)
EXHAUSTIVE_ONLY = ("strategies", "weights", "iterations", "per_iteration", "seed", "markdown", "figure")


def register(sub) -> None:
    p = sub.add_parser(
        "eval", help="evaluate a recorded session bag",
        description="Recompute the paper's eight depth metrics from a session bag, without a ROS runtime. "
                    "Protocol 'session' (default): after every planning iteration, prediction vs the ground-truth "
                    "topic; the numbers equal what the live `probemde session` printed. Protocol 'exhaustive' "
                    "(the paper's physical experiments, Table II / Fig. 5): on a bag from `probemde session "
                    "--exhaustive N` (or a lab's own recording of the camera and /probemde/measurements), replay "
                    "each strategy offline, snapping every query to the nearest recorded probe not yet used, and "
                    "evaluate on the recorded probes not given to the model - no dense ground truth used. "
                    "A damaged bag (cut short, corrupt chunks or summary) is read as far as it can be and, in "
                    "protocol 'session', a malformed message is skipped; both are reported on 'warning:' lines "
                    "(exit 0 while a completed iteration is left, else one error line and exit 2). A bag is data: "
                    "each topic is decoded only with its contract message type from the installed ROS 2 message "
                    "packages; an optional topic of another type is skipped with a 'warning:' line, a required "
                    "one is an error, and nothing a bag names is ever imported.")
    p.add_argument("bag", type=Path, help="session bag (rosbag2 directory or .mcap file)")
    p.add_argument("--protocol", choices=("session", "exhaustive"), default="session",
                   help="session: metrics per iteration vs the ground-truth topic (default); exhaustive: the "
                        "physical-experiment protocol on recorded probes")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the results as JSON to PATH")
    g = p.add_argument_group("exhaustive protocol")
    g.add_argument("--strategies", default=None, metavar="LIST",
                   help="comma-separated strategies to replay (default: every planner, plug-ins included)")
    g.add_argument("--weights", default=None, metavar="DIR",
                   help="ensemble weights directory or shipped name (default: the shipped ensemble for arm "
                        "touches, as `probemde session` records them, or $PROBEMDE_WEIGHTS); must be the "
                        "profile (resolution) that recorded the bag")
    g.add_argument("--iterations", type=non_negative_int, default=None, help="iterations per strategy (default: 5)")
    g.add_argument("--per-iteration", type=positive_int, default=None,
                   help="probes added per iteration (default: 5)")
    g.add_argument("--seed", type=seed, default=None,
                   help="seed of the strategies' random generators (default: 0); same seed, same numbers")
    g.add_argument("--markdown", type=Path, default=None, metavar="PATH",
                   help="write Table II (SqRel and RMSE in mm) as Markdown to PATH")
    g.add_argument("--figure", type=Path, default=None, metavar="PATH",
                   help="write the Fig. 5 style PNG (RGB, Voronoi ground truth, variance and prediction at 0 and "
                        "the final probe count of probemde, or of the first strategy replayed)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_core.evaluation.session_metrics import assemble_bag       # numpy, scipy: only when run
    from probemde_core.evaluation.session_record import TABLE_HEADER, metrics_line, results_doc

    if args.protocol == "exhaustive":
        return run_exhaustive_protocol(args)
    given = [f"--{k.replace('_', '-')}" for k in EXHAUSTIVE_ONLY if getattr(args, k) is not None]
    if given:
        raise ProbeMDEError(f"{', '.join(given)} only apply to --protocol exhaustive")
    assembler, _, report = assemble_bag(args.bag)
    for line in report.warnings():
        print(f"warning: {line}")
    skipped = f", {report.skipped_total} malformed message(s) skipped" if report.skipped_total else ""
    print(f"bag {args.bag}: strategy {assembler.strategy}, {len(assembler.snapshots)} iterations{skipped}")
    print(TABLE_HEADER)
    for snap in assembler.snapshots:
        print(metrics_line(snap))
    if args.json:
        doc = {**results_doc(assembler, {"bag": str(args.bag), "seed": assembler.seed, "source": "bag"}),
               "bag": str(args.bag), "skipped_messages": report.skipped, "warnings": report.warnings()}
        write_json(args.json, doc)
    return 0


def run_exhaustive_protocol(args: argparse.Namespace) -> int:
    from probemde_core.model.ensemble import Ensemble, arm_touch_weights
    from probemde_core.evaluation.exhaustive import load_probe_set, resolve_exhaustive_strategies, run_exhaustive
    from probemde_core.evaluation.exhaustive_report import check_writable, exhaustive_markdown, plot_exhaustive_figure
    from probemde_core.planning import planner_names, with_arm_touch_options

    names = resolve_exhaustive_strategies((args.strategies or ",".join(planner_names())).split(","))
    check_writable([args.json, args.markdown, args.figure])       # fail before the replay, not after it
    probe_set = load_probe_set(args.bag)
    weights = args.weights or arm_touch_weights()     # recorded contacts are an arm's touches, noise and all
    planner_config = with_arm_touch_options({}, names)
    ensemble = Ensemble.load(weights)
    figure_strategy = "probemde" if "probemde" in names else names[0]
    iterations = 5 if args.iterations is None else args.iterations
    per_iteration = args.per_iteration or 5
    print(f"bag {args.bag}: {len(probe_set)} recorded contacts; replaying {', '.join(names)} for {iterations} x "
          f"{per_iteration} probes")
    result = run_exhaustive(ensemble, probe_set, names, iterations, per_iteration, seed=args.seed or 0,
                            planner_config=planner_config, keep_predictions=[figure_strategy] if args.figure else (),
                            progress=lambda it: progress(it, total=iterations, desc="iterations"),
                            extra_config={"weights": str(weights), "planner_options": planner_config})
    doc = result.to_json()
    report = exhaustive_markdown(doc)
    print(report)
    if args.json:
        write_json(args.json, doc)
    if args.markdown:
        atomic_write(args.markdown, lambda tmp: Path(tmp).write_text(report, encoding="utf-8"))
    if args.figure:
        plot_exhaustive_figure(result, args.figure, figure_strategy)
        print(f"figure: {args.figure}")
    return 0
