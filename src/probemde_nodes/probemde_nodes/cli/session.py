"""`probemde session`: run the closed loop (camera, ensemble, planner, arm, recorder) on one scene."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from probemde_core.arm.policy import DEFAULT_POLICY, TRANSITS
from probemde_core.precision import PORTABLE_ENV, PRECISIONS

from .common import (DEVICE_FORMS, add_scene_options, check_device, device, non_negative_float, non_negative_int,
                     positive_float, positive_int, scene_spec, seed, view_index)


def _strategy(name: str) -> str:
    """A registered planner's name (the registry is imported only when --strategy is given)."""
    from probemde_core.planning import planner_names
    if name not in planner_names():
        raise argparse.ArgumentTypeError(f"unknown strategy '{name}' (choose from {', '.join(planner_names())})")
    return name


def register(sub) -> None:
    p = sub.add_parser(
        "session", help="run a closed-loop probing session over ROS 2",
        description="Start the ProbeMDE node graph (scene publisher, MDE ensemble server, SVGD probe planner, "
                    "arm driver, session recorder; the first four composed in one process unless --isolate), "
                    "run the probing loop on one scene, print "
                    "the eight metrics after every iteration, record every topic to an MCAP bag and draw the "
                    "paper's Fig. 4. ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE are taken from the "
                    "environment. Ctrl-C, SIGTERM and SIGHUP stop every node, finalise the bag and write the "
                    "results so far (exit code 128 + the signal).")
    p.add_argument("--seed", type=seed, default=None,
                   help="scene seed, a held-out (val or test) scene (default: the first of demo_seeds in "
                        "config/dataset.yaml, 200000, a test scene)")
    p.add_argument("--view", type=view_index, default=0,
                   help="camera view within the scene (default 0; of a --mesh, a camera place along its lumen)")
    add_scene_options(p, "--scene-kind")
    p.add_argument("--strategy", type=_strategy, default="probemde", metavar="NAME",
                   help="point-selection strategy: a planner's name (default probemde; the others: random, "
                        "spaced_random, farthest_point, greedy_variance, stein_variance, greedy_gradient, lookahead, "
                        "and a --plugin module's)")
    p.add_argument("--iterations", type=non_negative_int, default=5, help="probing iterations (default: 5)")
    p.add_argument("--per-iteration", type=positive_int, default=5, help="probes per iteration (default: 5)")
    p.add_argument("--epsilon", type=non_negative_float, default=0.0,
                   help="stop early once U_total <= EPSILON m^2 (default: 0, run the whole budget)")
    p.add_argument("--min-gain", type=non_negative_float, default=0.0, metavar="M2_PER_S",
                   help="stop early once the last iteration's fall of U_total per second of probing (the arm's "
                        "simulated seconds) is below this many m^2/s (default: 0, off)")
    p.add_argument("--retries", type=non_negative_int, default=0,
                   help="re-plan targets that gave no contact up to N times per iteration (default: 0)")
    p.add_argument("--arms", choices=("right", "left", "both"), default="both",
                   help="which arm(s) of the Virtuoso system probe and which reach the planner plans for "
                        "(default: both)")
    p.add_argument("--arm-transit", choices=TRANSITS, default=DEFAULT_POLICY.transit,
                   help="how the simulated arms get from one probe to the next: 'direct' (default), a partial "
                        "retraction and one joint-space line wherever that keeps clear of the predicted depth, or "
                        "'channel', retracted into the channel after every probe (as benchmark --arm-transit)")
    p.add_argument("--weights", default=None,
                   help="ensemble weights directory or shipped name (default: standard_noise, the shipped ensemble "
                        "for arm touches, 128x128, fine-tuned on arm-like noisy touches; 'default' is the one for "
                        "exact touches)")
    p.add_argument("--device", type=device, default="cpu", metavar="DEV",
                   help=f"torch device of the MDE server's and the planner's ensembles: {DEVICE_FORMS} (default cpu)")
    p.add_argument("--precision", choices=PRECISIONS, default="auto",
                   help="the ensembles' float precision: auto (bf16 where the CPU has it natively, else fp32), fp32, "
                        "bf16, or portable (fp32 with the CPU kernels pinned: the same rows on any x86 CPU, several "
                        "times slower per prediction; what make demo runs) (default: auto)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory for bag, figure, JSON and node logs (default: out/session_<seed>_<strategy>)")
    p.add_argument("--bag", type=Path, default=None, help="bag directory to write (default: OUT/bag)")
    p.add_argument("--json", type=Path, default=None, help="results JSON (default: OUT/session.json)")
    p.add_argument("--figure", type=Path, default=None, help="Fig. 4 style PNG (default: OUT/fig4.png)")
    p.add_argument("--exhaustive", type=positive_int, nargs="?", const=300, default=None, metavar="N",
                   help="no planning loop: probe the scene on a regular grid of about N (default 300) reachable "
                        "points with the arm and record every contact, for `probemde eval BAG --protocol "
                        "exhaustive` (the paper's physical-experiment protocol)")
    p.add_argument("--exhaustive-batch", type=positive_int, default=25, metavar="B",
                   help="with --exhaustive: targets sent per batch (default: 25)")
    p.add_argument("--keep-alive", action="store_true",
                   help="keep the graph running after the loop, until Ctrl-C or another stop signal (exit code "
                        "128 + the signal; the results are complete)")
    p.add_argument("--foxglove", type=port_number, default=None, metavar="PORT",
                   help="serve the live session over the Foxglove WebSocket protocol on localhost:PORT (open "
                        "ws://localhost:PORT in Foxglove; layout config/foxglove/probemde.json; at most 8 clients at a "
                        "time, the foxglove_view parameter max_clients)")
    p.add_argument("--camera-size", type=image_size, default=None, metavar="WxH",
                   help="image size of the simulated camera (default: the ensemble's grid, 128x128 for the shipped "
                        "ones, as the benchmark renders its scenes; another size is resized to that grid by the MDE "
                        "server)")
    p.add_argument("--output-resolution", type=output_resolution, default="model", metavar="SIZE",
                   help="size of /probemde/depth, its variance and camera info: 'model' (the ensemble's grid, the "
                        "default), 'camera' (the camera's image, RGB-guided upsampling) or WxH; the planner and "
                        "the session's metrics stay on the ensemble's grid")
    p.add_argument("--arm", choices=("sim", "crtk"), default="sim",
                   help="what answers the targets: 'sim', the simulated arm driver (default), or 'crtk', the CRTK arm "
                        "driver driving a CRTK robot (move_cp / servo_cp / measured_cp under /ves/right and "
                        "/ves/left), by default the simulated CRTK device, which runs in real time "
                        "(docs/HARDWARE.md); --arms still picks which arms")
    p.add_argument("--no-sim-device", action="store_true",
                   help="with --arm crtk: do not start the simulated CRTK device; a real robot's CRTK interface "
                        "answers")
    p.add_argument("--no-sim-arm", action="store_true",
                   help="do not start the simulated arm: an external driver answers /probemde/probe_targets")
    p.add_argument("--no-sim-camera", action="store_true",
                   help="do not start the simulated camera: an external driver publishes /camera/*")
    p.add_argument("--image-transport", choices=("raw", "compressed"), default="raw",
                   help="camera images the MDE server reads: 'raw' (/camera/image_raw, the default) or 'compressed' "
                        "(JPEG or PNG on /camera/image_raw/compressed, image_transport's topic; the simulated camera "
                        "then also sends lossless PNG)")
    p.add_argument("--camera-info", type=Path, default=None, metavar="FILE",
                   help="camera_info_manager calibration YAML of the camera: the MDE server uses it for every image "
                        "and publishes it on /camera/camera_info (the camera driver must not); a distorted "
                        "calibration's images are undistorted onto the pinhole camera of its K")
    p.add_argument("--isolate", action="store_true",
                   help="run every node in its own process, as ros2 launch would (default: the planner, arm "
                        "driver, MDE server and camera share one process, as in a ROS 2 component container, "
                        "which starts about twice as fast; the recorder and live view always run alone)")
    p.add_argument("--timeout", type=positive_float, default=600.0, help="give up after this many seconds")
    p.set_defaults(func=run, ros_args=[])
    p.epilog = ("ROS arguments for every node, after all options: --ros-args [--params-file FILE] "
                "[-p [NODE:]NAME:=VALUE] [-r FROM:=TO] ... (a params file holds sections 'NODE: ros__parameters: "
                "...'; it and -p override config/<node>.yaml and the session's own values).")


def port_number(text: str) -> int:
    """A TCP port (1-65535) for --foxglove."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a port number") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is not in 1-65535")
    return port


def image_size(text: str) -> tuple[int, int]:
    """WIDTHxHEIGHT (8..4096 each) for --camera-size."""
    w, _, h = text.lower().partition("x")
    try:
        size = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not WIDTHxHEIGHT (e.g. 256x256)") from None
    if not all(8 <= v <= 4096 for v in size):
        raise argparse.ArgumentTypeError(f"camera size {text} is outside 8x8 .. 4096x4096")
    return size


def output_resolution(text: str) -> str:
    """'model', 'camera' or WxH for --output-resolution (checked as the MDE server checks it)."""
    from probemde_core.errors import ProbeMDEError
    from probemde_core.resolution import output_size

    try:
        output_size(text, (1, 1), (1, 1))
    except ProbeMDEError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def check_camera_info(path: Path | None):
    """The calibration of --camera-info (None without one); ProbeMDEError, one line, for a file that is unreadable
    or holds a value no camera has."""
    if path is None:
        return None
    from probemde_core.camera_calibration import load_calibration

    return load_calibration(path)


#: the splits whose scenes a session may show: the ensemble never trained on them
HELD_OUT_SPLITS = ("val", "test")


def check_held_out(seed: int) -> None:
    """Refuse a scene the ensemble trained on (the benchmark refuses it too): a session shows held-out scenes."""
    from probemde_core.config import split_of_seed, split_seed_ranges
    from probemde_core.errors import ProbeMDEError

    where = split_of_seed(seed)
    if where in HELD_OUT_SPLITS:
        return
    ranges = split_seed_ranges()
    allowed = " or ".join(f"{name} {ranges[name][0]}:{ranges[name][1]}" for name in HELD_OUT_SPLITS if name in ranges)
    what = f"a {where} scene" if where else "in no split's range"
    raise ProbeMDEError(f"scene seed {seed} is {what} of config/dataset.yaml; a session shows held-out scenes only "
                        f"({allowed}), e.g. --seed {ranges['test'][0]}")


def run(args: argparse.Namespace) -> int:
    from probemde_nodes.ros_args import check_ros_args

    ros_args = tuple(check_ros_args(args.ros_args))     # before anything starts: one line if a file is bad
    calibration = check_camera_info(args.camera_info)   # likewise a bad calibration file
    if args.seed is not None:
        check_held_out(args.seed)
    if args.no_sim_device and args.arm != "crtk":
        from probemde_core.errors import ProbeMDEError
        raise ProbeMDEError("--no-sim-device is for --arm crtk (a real CRTK robot in place of the simulated device)")
    from probemde_nodes.session_runner import SessionInterrupted, SessionOptions, run_session   # rclpy only when run

    from probemde_core.evaluation.benchmark_figures import plot_scene_figure
    from probemde_core.config import demo_seeds
    from probemde_core.model.ensemble import arm_touch_weights, ensemble_resolution
    from probemde_core.io_utils import write_json
    from probemde_core.errors import ProbeMDEError
    from probemde_core.evaluation.session_record import TABLE_HEADER, metrics_line, results_doc, scene_result

    if args.seed is None:
        args.seed = demo_seeds()[0]
    if args.weights is None:
        args.weights = arm_touch_weights()
    check_device(args.device)
    if args.precision == "portable" and not args.device.startswith("cpu"):
        raise ProbeMDEError(f"--precision portable pins CPU kernels: use it with --device cpu, not {args.device}")
    if args.camera_size is None:           # the camera renders what the ensemble sees, as in the benchmark
        args.camera_size = ensemble_resolution(args.weights)
    if calibration is not None and not args.no_sim_camera and \
            (calibration.width, calibration.height) != tuple(args.camera_size):
        raise ProbeMDEError(f"--camera-info {args.camera_info} is a {calibration.width}x{calibration.height} camera "
                            f"but the simulated camera renders {args.camera_size[0]}x{args.camera_size[1]} "
                            f"(--camera-size)")
    mode = "exhaustive" if args.exhaustive else args.strategy
    out = args.out or Path("out") / f"session_{'external' if args.no_sim_camera else args.seed}_{mode}"
    bag = args.bag or out / "bag"
    opts = SessionOptions(seed=args.seed, view=args.view, scene_kind=scene_spec(args), strategy=args.strategy,
                          iterations=args.iterations,
                          per_iteration=args.per_iteration, epsilon=args.epsilon, weights=args.weights, bag=bag,
                          log_dir=out / "logs", sim_camera=not args.no_sim_camera, sim_arm=not args.no_sim_arm,
                          keep_alive=args.keep_alive, timeout_s=args.timeout, exhaustive=args.exhaustive or 0,
                          exhaustive_batch=args.exhaustive_batch, arms=args.arms, arm_transit=args.arm_transit,
                          min_gain=args.min_gain,
                          retries=args.retries, foxglove_port=args.foxglove, camera_size=args.camera_size,
                          output_resolution=args.output_resolution, isolate=args.isolate)
    opts.ros_args = ros_args
    opts.device, opts.precision = args.device, args.precision
    if args.precision == "portable":       # the node processes inherit the pins (the CLI set them before torch)
        os.environ.update(PORTABLE_ENV)
    opts.arm, opts.sim_device = args.arm, not args.no_sim_device
    opts.image_transport = args.image_transport
    opts.camera_info_file = str(args.camera_info.resolve()) if args.camera_info else ""
    if args.exhaustive:
        print(f"session: {scene_words(args)}, exhaustive probing of about {args.exhaustive} reachable grid points in "
              f"batches of {args.exhaustive_batch}; bag {bag}")
    else:
        where = scene_words(args)
        print(f"session: {where}, strategy {args.strategy}, {args.iterations} x {args.per_iteration} probes, arms "
              f"{args.arms}, ensemble {args.weights}; bag {bag}")
    if args.foxglove:
        print(f"live view: ws://localhost:{args.foxglove} (Foxglove: Open connection > Foxglove WebSocket)")
    print(TABLE_HEADER)
    t0 = time.perf_counter()
    interrupted = None
    try:
        monitor, timing = run_session(opts, lambda snap: print(metrics_line(snap), flush=True))
    except SessionInterrupted as exc:      # the graph is stopped and the bag finalised: keep what there is
        interrupted, monitor, timing = exc, exc.monitor, exc.timing
        if monitor is None:                # stopped before the graph existed: nothing was recorded
            raise
    assembler = monitor.assembler
    config = {**scene_config(args), "strategy": args.strategy, "device": args.device, "precision": args.precision,
              "iterations": args.iterations,
              "per_iteration": args.per_iteration, "epsilon": args.epsilon, "weights": args.weights or "default",
              "arms": args.arms, "arm_transit": args.arm_transit, "arm": args.arm, "retries": args.retries,
              "min_gain_m2_per_s": args.min_gain,
              "camera_size": list(args.camera_size) if args.camera_size and not args.no_sim_camera else None,
              "output_resolution": args.output_resolution,
              "timing": timing, "wall_s": time.perf_counter() - t0,
              "stopped_by": interrupted.signal_name if interrupted else assembler.done_reason}
    if args.exhaustive:
        config.update(exhaustive_summary(args, monitor.arm_status, assembler))
        for key in ("strategy", "iterations", "per_iteration", "epsilon", "retries", "min_gain_m2_per_s"):
            config.pop(key)
    if args.image_transport != "raw" or args.camera_info:
        config["camera"] = {"image_transport": args.image_transport, "camera_info": opts.camera_info_file or None}
    doc = {**results_doc(assembler, config), "bag": str(bag)}
    json_path = args.json or out / "session.json"
    write_json(json_path, doc)
    figure = args.figure or out / "fig4.png"
    if assembler.snapshots and assembler.snapshots[-1].ground_truth is not None:
        scene = scene_result(assembler)
        if scene.rgb is None:
            print("figure: skipped, no camera image reached the monitor", file=sys.stderr)
        else:
            plot_scene_figure(scene, figure, assembler.strategy)
            print(f"figure: {figure}")
    if args.exhaustive:
        e = config["exhaustive"]
        print(f"exhaustive: {e['targets']} grid points probed, {e['contacts']} made contact; evaluate with "
              f"`probemde eval {bag} --protocol exhaustive`")
    print(f"results: {json_path}\nbag: {bag}\nsession wall time {config['wall_s']:.1f} s")
    if interrupted is not None:
        print(f"probemde session: interrupted by {interrupted.signal_name} after {len(assembler.snapshots)} "
              f"prediction(s); the results so far are in {json_path}", file=sys.stderr)
        return interrupted.exit_code
    if "node_died" in timing:
        print(f"probemde session: error: {timing['node_died']}", file=sys.stderr)
        return 1
    if "kept_alive_until" in timing:        # the graph ran until a stop signal: the shell's 128 + the signal
        return 128 + signal.Signals[timing["kept_alive_until"]]
    return 0


def scene_words(args: argparse.Namespace) -> str:
    """How the header names the scene: the simulated camera's seed (and view); an external camera has neither."""
    if args.no_sim_camera:
        return "external camera (--no-sim-camera: /camera/* from your driver)"
    return f"seed {args.seed}" + (f" view {args.view}" if args.view else "")


def scene_config(args: argparse.Namespace) -> dict:
    """session.json's scene: the simulated seed (and view), or no seed for an external camera."""
    if args.no_sim_camera:
        return {"seed": None, "camera_source": "external"}
    return {"seed": args.seed, **({"view": args.view} if args.view else {})}


def exhaustive_summary(args: argparse.Namespace, arm_status: dict, assembler) -> dict:
    """How the exhaustive probing went: grid points asked for and sent, contacts, the arm's outcome counts."""
    statuses = {k[len("status_"):]: int(v) for k, v in arm_status.items() if k.startswith("status_")}
    targets = assembler.snapshots[-1].probes if assembler.snapshots else 0
    return {"exhaustive": {"requested": args.exhaustive, "batch": args.exhaustive_batch, "targets": targets,
                           "probed": int(arm_status.get("probes", 0)), "contacts": int(arm_status.get("contacts", 0)),
                           "statuses": statuses}}
