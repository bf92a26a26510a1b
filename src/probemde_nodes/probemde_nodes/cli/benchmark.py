"""`probemde benchmark`: the simulated Table I benchmark of every probe strategy on held-out scenes."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from probemde_core.arm.policy import APPROACHES, DEFAULT_POLICY, ORDERS, TRANSITS, ProbePolicy
from probemde_core.errors import ProbeMDEError

from .common import (DEVICE_FORMS, add_engine_choice, add_json_option, add_scene_options, check_device, device,
                     non_negative_float, non_negative_int, positive_int, progress, scene_spec, seed, seed_range)

DESCRIPTION = """\
Reproduce the paper's Table I in simulation. For each scene seed the scene is rendered at the
ensemble's resolution, the ensemble predicts with no touches, then every strategy adds
--per-iteration probes per iteration for --iterations iterations (touched depth = ground-truth
depth at the chosen pixel); the eight metrics and the quality of the ensemble's uncertainty
(Spearman of std vs error, Gaussian NLL, coverage) are taken after every iteration, plus the
RGB-only 'no_sparse' baseline. Prints Table I (mean +/- 95% CI; SqRel and RMSE in millimetres) and
writes JSON (metres), Markdown and figures on request. Scenes must come from the test seed range of
config/dataset.yaml (--split val benchmarks validation scenes, for choosing planner options)."""

def _known_strategies() -> tuple[str, ...]:
    """no_sparse and every registered planner (plug-ins included), in the report's order."""
    from probemde_core.planning import planner_names
    return ("no_sparse",) + planner_names()


def _strategies(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of strategies")
    known = _known_strategies()
    bad = [n for n in names if n not in known]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown strategy '{bad[0]}' (choose from {', '.join(known)})")
    return names


def planner_option(text: str) -> tuple[str, str, object]:
    """'probemde.step_size=0.02' -> ('probemde', 'step_size', 0.02)."""
    try:
        key, value = text.split("=", 1)
        strategy, option = key.split(".", 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected STRATEGY.OPTION=VALUE, got '{text}'") from None
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return strategy.strip(), option.strip(), parsed


#: the options that act with --probe arm only, and their defaults (a changed one without it is an error)
#: the arm flags' defaults: the probing policy's (arm.policy.ProbePolicy), the predicted reach mask and both arms
ARM_DEFAULTS = {"arm_mask": "predicted", "arm_margin_std": DEFAULT_POLICY.reach_margin_std,
                "arm_order": DEFAULT_POLICY.order,
                "arm_approach": DEFAULT_POLICY.approach, "arm_transit": DEFAULT_POLICY.transit, "arms": "both"}


def register(subparsers) -> None:
    p = subparsers.add_parser("benchmark", help="the simulated Table I benchmark of every probe strategy",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", metavar="DIR", type=Path, default=None,
                   help="ensemble directory written by `probemde train`, or a shipped one by name: 'default' "
                        "(= 'standard', 128x128), 'standard_noise' (128x128, fine-tuned on arm-like noisy touches), "
                        "'cpu' (64x64), 'cpu_si' (the paper's recipe at 64x64: K=3, "
                        "scale-invariant loss) or 'noise_aware' (64x64, trained on arm-like noisy touches; "
                        "docs/MODEL_CARD.md) (default: 'default' with --probe gt, 'standard_noise' with --probe arm)")
    p.add_argument("--seeds", metavar="A:B", type=seed_range, default=None,
                   help="half-open range of scene seeds (default: the first 50 seeds of the split's range)")
    p.add_argument("--split", choices=("test", "val"), default="test",
                   help="seed range the scenes must come from: test (held-out numbers, default) or val "
                        "(for choosing planner options; never tune on test)")
    p.add_argument("--iterations", metavar="N", type=non_negative_int, default=5,
                   help="probe iterations per strategy (default 5, as in the paper)")
    p.add_argument("--per-iteration", metavar="K", type=positive_int, default=5,
                   help="probe points added per iteration (default 5, as in the paper)")
    p.add_argument("--strategies", metavar="LIST", type=_strategies, default=None,
                   help="comma-separated strategies (default all: no_sparse and every planner, the paper's random, "
                        "greedy_variance, stein_variance, greedy_gradient and probemde, the coverage designs "
                        "spaced_random and farthest_point, lookahead, and a --plugin module's)")
    p.add_argument("--planner-option", metavar="S.OPT=VALUE", type=planner_option, action="append", default=[],
                   help="set a planner option, e.g. probemde.step_size=0.02 (repeatable; VALUE parsed as JSON)")
    p.add_argument("--generator-seed", metavar="N", type=seed, default=0,
                   help="seed of the planners' random generators (default 0)")
    p.add_argument("--device", type=device, default="cpu", metavar="DEV",
                   help=f"torch device for the ensemble: {DEVICE_FORMS} (default cpu)")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16", "portable"), default=None,
                   help="ensemble inference precision (default: auto, bf16 where the hardware does bf16 natively, "
                        "else fp32; portable: fp32 with the CPU kernels pinned, the same rows on any x86 CPU and "
                        "thread count, several times slower)")
    p.add_argument("--uncertainty", choices=("depth", "log_depth"), default="depth",
                   help="U is the ensemble variance of depth (m^2, the paper's; default) or of log depth "
                        "(relative; an experiment, see docs/BENCHMARKS.md)")
    add_json_option(p)
    p.add_argument("--markdown", metavar="PATH", type=Path, default=None,
                   help="write the Markdown tables (Table I, per-probe AbsRel/RMSE, paired comparison, "
                        "uncertainty quality, timing)")
    p.add_argument("--figure", metavar="PATH", type=Path, default=None,
                   help="write the paper's Fig. 4 (RGB, ground truth, variance and prediction at 0 and final "
                        "probes, probes marked) for one scene as a PNG")
    p.add_argument("--figure-seed", metavar="S", type=seed, default=None,
                   help="scene seed of --figure (default: the first benchmark seed; must be in the split)")
    p.add_argument("--figure-strategy", metavar="NAME", default="probemde",
                   help="strategy shown in --figure (default probemde)")
    p.add_argument("--plots", metavar="DIR", type=Path, default=None,
                   help="write metrics_vs_probes.png, planning_time.png, calibration.png (observed vs "
                        "nominal coverage of the ensemble std) and, with --probe arm, metrics_vs_seconds.png (error "
                        "against simulated probing time) into DIR")
    add_scene_options(p, "--scene-kind")
    p.add_argument("--probe", metavar="SENSOR", default="gt",
                   help="touched depth: 'gt' = ground truth at the chosen pixel (the paper's simulation, default); "
                        "'arm' = the simulated concentric-tube arm probes it (planners choose reachable pixels; "
                        "failed probes count as attempts, not contacts; the arm-touch ensemble, standard_noise, and "
                        "the planner options for arm touches, e.g. lookahead.relative=true, unless given); a "
                        "--plugin module may add its own sensor")
    p.add_argument("--arm-mask", choices=("predicted", "ground_truth"), default=ARM_DEFAULTS["arm_mask"],
                   help="with --probe arm: judge reach from each iteration's predicted depth (default, as a real "
                        "system must) or from the true depth (optimistic)")
    p.add_argument("--arm-margin-std", metavar="K", type=non_negative_float, default=ARM_DEFAULTS["arm_margin_std"],
                   help="with --probe arm and the predicted mask: keep only pixels an arm also reaches in the "
                        "predicted depth made K predicted standard deviations shallower (default 0: the mean alone)")
    p.add_argument("--arm-order", choices=ORDERS, default=ARM_DEFAULTS["arm_order"],
                   help="with --probe arm: probe each batch in the order that moves the arms least (default) or "
                        "in the planner's order; the simulated probing seconds are reported")
    p.add_argument("--arm-approach", choices=APPROACHES, default=ARM_DEFAULTS["arm_approach"],
                   help="with --probe arm: start each probe's slow trace probing.standoff_m (config/arm.yaml) in "
                        "front of the predicted surface, the tubes extending there at approach speed (default), or "
                        "at the ray's first reachable point")
    p.add_argument("--arm-transit", choices=TRANSITS, default=ARM_DEFAULTS["arm_transit"],
                   help="with --probe arm: how the tubes get from one probe to the next: 'direct' (default): backed "
                        "off along the last trace, then a partial retraction and one joint-space line wherever that "
                        "keeps probing.transit_clearance_m from the predicted tissue (else via the channel), or "
                        "'channel': retracted into the channel and extended again after every probe")
    p.add_argument("--arms", choices=("right", "left", "both"), default=ARM_DEFAULTS["arms"],
                   help="with --probe arm: which arm(s) of the Virtuoso system probe (default both: a pixel is "
                        "reachable if either arm reaches it, and goes to an arm that does)")
    p.add_argument("--retries", metavar="N", type=non_negative_int, default=0,
                   help="re-plan failed targets from the same prediction up to N times per iteration (default 0, "
                        "as in the paper); attempts and contacts are reported apart")
    p.add_argument("--min-gain", metavar="M2_PER_S", type=non_negative_float, default=0.0,
                   help="with --probe arm: a strategy stops once its last iteration's fall of U_total per simulated "
                        "second of probing is below this many m^2/s; its later entries repeat its last (default 0, "
                        "off: every strategy spends the whole budget)")
    add_engine_options(p, "scenes")
    p.set_defaults(func=run)


def add_engine_options(p: argparse.ArgumentParser, what: str = "scenes") -> None:
    """--jobs, --engine and --address: where the benchmark's scenes run."""
    p.add_argument("--jobs", metavar="N", type=positive_int, default=None,
                   help=f"benchmark N {what} at once, each in its own process with one torch thread (default: 1 "
                        "with --engine local, one process with torch's threads; one per CPU of the cluster with "
                        "--engine ray). The numbers equal a one-process run with OMP_NUM_THREADS=1 on either "
                        "engine; each scene's timings are its own process's, so they are only comparable within "
                        "one run")
    add_engine_choice(p)


def setup(args: argparse.Namespace) -> dict:
    """Check the arguments and load what the benchmark needs: ``run_benchmark``'s keyword arguments (the loaded
    ensemble, RGB-only model, planner options and touch sensor), before any scene runs."""
    if args.precision == "portable":         # the kernels are chosen as torch loads: pin them first
        from probemde_core.precision import pin_portable_kernels

        pin_portable_kernels()
    from probemde_core.engine import check_engine
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.config import split_seed_ranges
    from probemde_core.model.ensemble import Ensemble, arm_touch_weights, load_rgb_only
    from probemde_core.io_utils import ensure_writable_dir
    from probemde_core.planning import with_arm_touch_options
    from probemde_core.sensing import make_touch_sensor, touch_sensor_class
    from probemde_core.sim.scene import scene_class

    if args.seeds is None:
        lo, hi = split_seed_ranges()[args.split]
        args.seeds = (lo, min(lo + 50, hi))
    seeds = list(range(*args.seeds))
    bm.check_seeds(seeds, args.split)
    strategies = bm.resolve_strategies(bm.strategy_names() if args.strategies is None else args.strategies)
    args.scene_kind = scene_spec(args)
    touch_sensor_class(args.probe), scene_class(args.scene_kind)      # a name nothing registered: one line, now
    if args.figure_seed is not None:
        bm.check_seeds([args.figure_seed], args.split)
    if args.figure is not None and args.figure_strategy not in strategies:
        raise ProbeMDEError(f"--figure-strategy {args.figure_strategy} is not among --strategies")
    planner_config: dict[str, dict] = {}
    for strategy, option, value in args.planner_option:
        if strategy not in strategies or strategy == bm.NO_SPARSE:
            raise ProbeMDEError(f"--planner-option for '{strategy}', which is not a benchmarked planner")
        planner_config.setdefault(strategy, {})[option] = value
    for strategy, options in planner_config.items():      # refuse a bad option now, not after loading the ensemble
        bm.make_planner(strategy, **options)
    if args.probe == "arm":                  # the options chosen for arm touches, under the user's own
        planner_config = with_arm_touch_options(planner_config, strategies)
    for path in (args.json, args.markdown, args.figure):
        if path is not None:
            ensure_writable_dir(path.parent if str(path.parent) else ".")
    if args.plots is not None:
        ensure_writable_dir(args.plots)
    if args.min_gain and args.probe != "arm":
        raise ProbeMDEError("--min-gain needs probing times: use it with --probe arm")
    arm_only = ["--" + k.replace("_", "-") for k, default in ARM_DEFAULTS.items() if getattr(args, k) != default]
    if arm_only and args.probe != "arm":
        raise ProbeMDEError(f"{', '.join(arm_only)}: arm options, which need --probe arm (the touches are ideal now)")
    if args.weights is None and args.probe == "arm":
        args.weights = arm_touch_weights()
    check_device(args.device)
    check_engine(args.engine, args.address)

    ensemble = Ensemble.load(args.weights, device=args.device, precision=args.precision,
                             uncertainty=args.uncertainty)
    rgb_only = load_rgb_only(args.weights, device=args.device, precision=args.precision) \
        if bm.NO_SPARSE in strategies else None
    if args.figure and args.figure_seed is None:        # the figure's scene: the first benchmarked one
        args.figure_seed = seeds[0]
    keep = [args.figure_seed] if args.figure and args.figure_seed in seeds else []
    sensor_options: dict = {}
    if args.probe == "arm":
        from probemde_core.arm.arm_config import arm_selection, load_arm_configs

        policy = ProbePolicy(order=args.arm_order, approach=args.arm_approach, transit=args.arm_transit,
                             reach_margin_std=args.arm_margin_std)
        sensor_options = dict(cfg=load_arm_configs(arm_selection(args.arms)), mask_from=args.arm_mask, policy=policy)
    world = make_touch_sensor(args.probe, seed=args.generator_seed, scene_kind=args.scene_kind, **sensor_options)
    return dict(
        ensemble=ensemble, seeds=seeds, iterations=args.iterations, per_iteration=args.per_iteration,
        strategies=strategies, rgb_only=rgb_only, planner_config=planner_config, split=args.split,
        generator_seed=args.generator_seed, keep_arrays_for=keep,
        progress=lambda it: progress(it, total=len(seeds), desc="benchmark", unit="scene"),
        extra_config={"probe": args.probe, **({"scene_kind": args.scene_kind} if args.scene_kind != "airway" else {}),
                      **({"arm_mask": args.arm_mask, "arm_order": args.arm_order,
                                               "arm_approach": args.arm_approach, "arms": args.arms,
                                               "arm_transit": args.arm_transit,
                                               "arm_margin_std": args.arm_margin_std}
                                              if args.probe == "arm" else {})},
        world=world, retries=args.retries, min_gain_m2_per_s=args.min_gain, jobs=args.jobs, engine=args.engine,
        address=args.address)


def run(args: argparse.Namespace) -> int:
    from probemde_core.evaluation import benchmark as bm
    from probemde_core.evaluation.benchmark_figures import (plot_calibration, plot_metrics_vs_probes, plot_metrics_vs_seconds,
                                                 plot_planning_time, plot_scene_figure)
    from probemde_core.evaluation.benchmark_report import markdown_report
    from probemde_core.io_utils import atomic_write, write_json

    options = setup(args)
    result = bm.run_benchmark(**options)
    ensemble, seeds, world = options["ensemble"], options["seeds"], options["world"]
    planner_config = options["planner_config"]
    figure_seed = args.figure_seed
    doc = result.to_json()
    report = markdown_report(doc)
    print(report)
    if args.json is not None:
        write_json(args.json, doc)
    if args.markdown is not None:
        atomic_write(args.markdown, lambda tmp: Path(tmp).write_text(report, encoding="utf-8"))
    if args.plots is not None:
        plot_metrics_vs_probes(doc, args.plots / "metrics_vs_probes.png")
        plot_planning_time(doc, args.plots / "planning_time.png")
        plot_calibration(doc, args.plots / "calibration.png")
        if args.probe == "arm":
            plot_metrics_vs_seconds({"": doc}, args.plots / "metrics_vs_seconds.png")
    if args.figure is not None:
        if figure_seed in seeds:
            scene = next(s for s in result.scenes if s.seed == figure_seed)
        else:
            planners = {n: bm.make_planner(n, **planner_config.get(n, {})) for n in [args.figure_strategy]}
            scene = bm.run_scene(ensemble, figure_seed, planners, args.iterations, args.per_iteration,
                                 generator_seed=args.generator_seed, keep_arrays=True, world=world,
                                 retries=args.retries, min_gain_m2_per_s=args.min_gain)
        plot_scene_figure(scene, args.figure, strategy=args.figure_strategy, split=args.split)
    written = [str(p) for p in (args.json, args.markdown, args.figure) if p is not None]
    if args.plots is not None:
        written.append(str(args.plots))
    if written:
        print("wrote " + ", ".join(written), file=sys.stderr)
    return 0
