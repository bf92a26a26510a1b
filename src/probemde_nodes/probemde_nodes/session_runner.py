"""The closed-loop session: start the node graph (the torch nodes composed in one process, as a ROS 2 component
container would run them; or every node in its own process, as `ros2 launch` would), watch it through a monitor
node, print the metrics after every iteration, and shut everything down cleanly - also on Ctrl-C or when a node
dies - so the bag is always finalised.

A blocking Python facade over the ROS graph, in the spirit of nav2_simple_commander.
"""
from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from probemde_core.arm.policy import DEFAULT_POLICY
from probemde_core.wire.contract import (ARM_DRIVER, CRTK_ARM_DRIVER, FOXGLOVE_VIEW, MDE_SERVER, NODES, PROBE_PLANNER,
                                         SCENE_PUBLISHER, SESSION_MONITOR, SESSION_RECORDER, SIM_CRTK_ARM, TOPICS,
                                         ArmStatus, PlannerStatus, ServerStatus, StatusError, encode_status)
from probemde_core.arm.arm_config import arm_selection
from probemde_core.model.ensemble import ARM_TOUCH_WEIGHTS
from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation.session_record import SessionAssembler, IterationSnapshot

from .conversions import cloud_to_numpy, compressed_to_numpy, image_to_numpy, stamp_ns, status_records
from .node_util import STATUS_READER_QOS, Throttled, camera_reader_qos, recording_qos, topic_qos
from .processes import NodeProcess, start_container, start_node, stop_nodes

# the graph's nodes are contract.NODES: run_session starts the recorder (and the live view), then the rest composed in
# one process (COMPOSED, built readers first); or, isolated, the recorder, planner and arm, then the MDE server, then
# the camera, each group once the previous one is discovered. stop_nodes stops them in reverse, the recorder last

#: which arm driver answers the targets: the simulated arms' own, or the CRTK driver of a CRTK robot
ARM_SIM, ARM_CRTK = "sim", "crtk"
ARMS = (ARM_SIM, ARM_CRTK)

#: the nodes that share one process unless the session is isolated: those that import torch, in build order
COMPOSED = (PROBE_PLANNER, ARM_DRIVER, MDE_SERVER, SCENE_PUBLISHER)


class SessionError(ProbeMDEError):
    """The session could not complete (a node died, or it timed out)."""


#: Signals that stop a session the way Ctrl-C does (timeout, systemd and docker send SIGTERM; a closed terminal
#: SIGHUP): the nodes are stopped in order, the bag is finalised, and the results so far are kept.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class SessionInterrupted(KeyboardInterrupt):
    """A stop signal ended the session early; ``monitor`` and ``timing`` hold what was recorded until then."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.monitor: SessionMonitor | None = None
        self.timing: dict = {}

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal number (130 for Ctrl-C, 143 for SIGTERM, 129 for SIGHUP)."""
        return 128 + self.signum


class SessionMonitor(Node):
    """Listens to the graph like any other stack and rebuilds the per-iteration record."""

    def __init__(self, on_snapshot: Callable[[IterationSnapshot], None], expect_ground_truth: bool = True,
                 image_transport: str = "raw"):
        super().__init__(SESSION_MONITOR)
        self.assembler = SessionAssembler(expect_ground_truth=expect_ground_truth)
        self.on_snapshot = on_snapshot
        self.compute = {"ensemble_ms": 0.0, "planner_ms": 0.0, "arm_compute_s": 0.0, "arm_simulated_s": 0.0}
        self.arm: ArmStatus | None = None         # the arm driver's last status
        self.arm_status: dict[str, str] = {}     # ... as its published values (probes, contacts, status_<outcome>)
        self._seen_predictions: set[int] = set()
        self.warn = Throttled(self.get_logger().warning)
        for key, kind, enc in (("depth", "depth", "32FC1"), ("variance", "variance", "32FC1"),
                               ("gradient", "gradient", "32FC1"), ("ground_truth", "ground_truth", "32FC1"),
                               ("image", "rgb", "rgb8")):
            if key == "image" and image_transport == "compressed":
                continue                           # the RGB comes compressed (below), as the MDE server reads it
            # queue deeply (like the recorder): a monitor starved of CPU must not lose the image of a snapshot; the
            # camera's image best-effort, so a sensor-data driver (--no-sim-camera) matches too
            self.create_subscription(Image, TOPICS[key], lambda m, k=kind, e=enc: self.on_image(k, e, m),
                                     recording_qos(camera_reader_qos(TOPICS[key])))
        if image_transport == "compressed":
            self.create_subscription(CompressedImage, TOPICS["image_compressed"], self.on_compressed,
                                     recording_qos(camera_reader_qos(TOPICS["image_compressed"])))
        self.create_subscription(DiagnosticArray, TOPICS["status"], self.on_status, STATUS_READER_QOS)
        self.create_subscription(PointCloud2, TOPICS["targets"], self.on_targets, topic_qos(TOPICS["targets"]))

    def on_compressed(self, msg: CompressedImage) -> None:
        """The camera's RGB from a compressed image (JPEG or PNG), for the figure."""
        try:
            rgb = compressed_to_numpy(msg)
        except ValueError:
            return
        self.emit(self.assembler.add_image("rgb", stamp_ns(msg.header.stamp), rgb))

    def emit(self, snaps: list[IterationSnapshot]) -> None:
        for s in snaps:
            self.on_snapshot(s)

    def on_image(self, kind: str, encoding: str, msg: Image) -> None:
        try:
            array = image_to_numpy(msg, encoding)
        except ValueError:
            return
        self.emit(self.assembler.add_image(kind, stamp_ns(msg.header.stamp), array))

    def on_status(self, msg: DiagnosticArray) -> None:
        for record in status_records(msg, self.on_bad_status):
            if isinstance(record, ServerStatus):
                if record.image_stamp_ns not in self._seen_predictions:
                    self._seen_predictions.add(record.image_stamp_ns)
                    self.compute["ensemble_ms"] += record.predict_ms
            elif isinstance(record, PlannerStatus):
                self.compute["planner_ms"] = record.planner_ms_total
            elif isinstance(record, ArmStatus):
                self.arm, self.arm_status = record, encode_status(record)[2]
                self.compute["arm_compute_s"] = record.compute_s
                self.compute["arm_simulated_s"] = record.simulated_s
            self.emit(self.assembler.add_record(record))

    def on_bad_status(self, exc: StatusError) -> None:
        self.warn(f"dropping status: {exc}")

    def on_targets(self, msg: PointCloud2) -> None:
        try:
            cols = cloud_to_numpy(msg, ("u", "v"))
        except ValueError:
            return
        self.assembler.add_targets(np.stack([cols["u"], cols["v"]], 1).round().astype(np.int64))


@dataclass
class SessionOptions:
    seed: int = 200000
    view: int = 0                       # the camera view within the scene (of a mesh: a place along its lumen)
    scene_kind: str = "airway"          # the scene source of the simulated camera (sim.scene; plug-ins add theirs)
    strategy: str = "probemde"
    iterations: int = 5
    per_iteration: int = 5
    epsilon: float = 0.0
    weights: str = ARM_TOUCH_WEIGHTS    # '' = the nodes' own default (the shipped 'default')
    device: str = "cpu"                 # torch device of the MDE server's and the planner's ensembles
    precision: str = "auto"             # their float precision (precision.PRECISIONS)
    bag: Path = Path("out/session/bag")
    log_dir: Path = Path("out/session/logs")
    sim_camera: bool = True
    sim_arm: bool = True
    keep_alive: bool = False
    exhaustive: int = 0                 # > 0: probe a grid of about N reachable points, no planning loop
    exhaustive_batch: int = 25
    timeout_s: float = 600.0
    arms: str = "both"                  # right | left | both: the arms that probe, and whose reach is planned for
    arm_transit: str = DEFAULT_POLICY.transit   # arm.policy.TRANSITS: how the simulated arms get from probe to probe
    min_gain: float = 0.0               # the planner's gain stop [m^2/s]; 0 = off
    retries: int = 0
    foxglove_port: int | None = None    # serve the live view (foxglove_view node) on this port
    camera_size: tuple[int, int] | None = None   # (width, height) of the simulated camera; None = its default
    output_resolution: str = "model"    # the MDE server's depth size: model | camera | WxH
    isolate: bool = False               # every node in its own process (default: COMPOSED share one)
    extra_params: dict = field(default_factory=dict)
    image_transport: str = "raw"        # the camera images the MDE server and the monitor read: raw | compressed
    camera_info_file: str = ""          # camera_info_manager YAML the MDE server uses and publishes ('' = the camera's)
    ros_args: tuple[str, ...] = ()      # the user's --ros-args for every node process (ros_args.check_ros_args)
    arm: str = "sim"                    # ARMS: the simulated arm driver, or the CRTK driver (and its simulated device)
    sim_device: bool = True             # with arm 'crtk': start the simulated CRTK device (False: a real robot's)


def session_nodes(opts: SessionOptions) -> list[str]:
    """The nodes the session starts: contract.NODES less the simulated camera / arm where external drivers
    replace them, plus the live view when it has a port."""
    wanted = [n for n in NODES if (n != SCENE_PUBLISHER or opts.sim_camera) and (n != ARM_DRIVER or opts.sim_arm)]
    if opts.arm == ARM_CRTK and ARM_DRIVER in wanted:     # the CRTK driver in its place, and the device it drives
        wanted[wanted.index(ARM_DRIVER)] = CRTK_ARM_DRIVER
        wanted += [SIM_CRTK_ARM] if opts.sim_device else []
    return wanted + ([FOXGLOVE_VIEW] if opts.foxglove_port else [])


def depth_readers(opts: SessionOptions) -> list[str]:
    """The session's nodes that read /probemde/depth (all but the server and the camera) and its monitor: the
    server's first prediction waits for them."""
    return [n for n in session_nodes(opts) if n not in (MDE_SERVER, SCENE_PUBLISHER, SIM_CRTK_ARM)] + [SESSION_MONITOR]


def node_params(opts: SessionOptions) -> dict[str, dict]:
    arms = list(arm_selection(opts.arms))
    p = {
        SESSION_RECORDER: {"bag": str(opts.bag)},
        SCENE_PUBLISHER: {"seed": opts.seed, **({"view": opts.view} if opts.view else {}),
                          **({"scene_kind": opts.scene_kind} if opts.scene_kind != "airway" else {}),
                          **({"width": int(opts.camera_size[0]), "height": int(opts.camera_size[1])}
                                               if opts.camera_size else {}),
                          # compressed: lossless PNG, so the depth is the raw images' to the last bit
                          **({"compressed_format": "png"} if opts.image_transport == "compressed" else {}),
                          **({"publish_camera_info": False} if opts.camera_info_file else {})},
        MDE_SERVER: {"output_resolution": opts.output_resolution, "image_transport": opts.image_transport,
                     **({"camera_info_file": opts.camera_info_file} if opts.camera_info_file else {}),
                     "first_readers": ",".join(depth_readers(opts)),
                     **({"weights": opts.weights} if opts.weights else {}),
                     **({"device": opts.device} if opts.device != "cpu" else {}),
                     **({"precision": opts.precision} if opts.precision != "auto" else {})},
        PROBE_PLANNER: {"strategy": opts.strategy, "iterations": opts.iterations,
                        "per_iteration": opts.per_iteration, "epsilon": float(opts.epsilon),
                        "exhaustive": int(opts.exhaustive), "exhaustive_batch": int(opts.exhaustive_batch),
                        "arm_configs": arms, "min_gain": float(opts.min_gain), "retries": int(opts.retries),
                        **({"weights": opts.weights} if opts.weights else {}),    # lookahead predicts with them too
                        **({"device": opts.device} if opts.device != "cpu" else {}),
                        **({"precision": opts.precision} if opts.precision != "auto" else {}),
                        **({"scene_seed": opts.seed} if opts.sim_camera else {})},  # the benchmark row's draws
        ARM_DRIVER: {"seed": 0, "scene_seed": opts.seed, "stream": opts.strategy, "arm_configs": arms,
                     "probe_transit": opts.arm_transit,
                     # the most its planner sends at once: a larger batch is refused
                     "max_targets_per_batch": max(int(opts.per_iteration), int(opts.exhaustive_batch))},
        # --arm crtk: the driver probes with the arm configs' nominal models; the device simulates the arms as the
        # simulated driver does (its model errors drawn from the same generator)
        CRTK_ARM_DRIVER: {"arm_configs": arms, "transit": opts.arm_transit,
                          "max_targets_per_batch": max(int(opts.per_iteration), int(opts.exhaustive_batch))},
        SIM_CRTK_ARM: {"seed": 0, "scene_seed": opts.seed, "stream": opts.strategy, "arm_configs": arms},
        FOXGLOVE_VIEW: {"port": int(opts.foxglove_port or 0)},
    }
    for name, extra in opts.extra_params.items():
        p.setdefault(name, {}).update(extra)
    return p


def cli_default_options(**changes) -> SessionOptions:
    """The options of a plain `probemde session` (what its CLI fills in: the first demo seed, the arm-touch
    ensemble and a camera at its grid), with ``changes``."""
    from probemde_core.config import demo_seeds
    from probemde_core.model.ensemble import arm_touch_weights, ensemble_resolution

    weights = changes.pop("weights", None) or arm_touch_weights()
    base = {"seed": demo_seeds()[0], "weights": weights, "camera_size": ensemble_resolution(weights)}
    return SessionOptions(**{**base, **changes})


def launch_params(opts: SessionOptions | None = None) -> dict[str, dict]:
    """Each node's parameters when the graph runs without the session's monitor (the launch file, `ros2 launch`):
    the session's own (node_params; default: cli_default_options()), the monitor left out of the server's first
    readers, so the first prediction does not wait for a reader that never comes."""
    opts = opts or cli_default_options()
    p = node_params(opts)
    readers = p[MDE_SERVER]["first_readers"].split(",")
    p[MDE_SERVER]["first_readers"] = ",".join(n for n in readers if n != SESSION_MONITOR)
    return {name: p[name] for name in session_nodes(opts)}


#: (endpoint kind, topic) whose discovery shows that a node we started is up and listening
READY_ENDPOINT = {SESSION_RECORDER: ("subscription", TOPICS["depth"]),
                  PROBE_PLANNER: ("subscription", TOPICS["depth"]),
                  ARM_DRIVER: ("subscription", TOPICS["targets"]),
                  CRTK_ARM_DRIVER: ("subscription", TOPICS["targets"]),
                  SIM_CRTK_ARM: ("subscription", TOPICS["scene"]),
                  FOXGLOVE_VIEW: ("subscription", TOPICS["depth"]),
                  MDE_SERVER: ("publisher", TOPICS["depth"]),
                  SCENE_PUBLISHER: ("publisher", TOPICS["ground_truth"])}


def graph_ready(monitor: Node, names: list[str], ready_s: dict[str, float] | None = None, now_s: float = 0.0) -> bool:
    """True once the monitor discovered the READY_ENDPOINT of every node in ``names``; ``ready_s`` gets, for each
    node seen ready for the first time, ``now_s``."""
    ready = True
    for name in names:
        if ready_s is not None and name in ready_s:
            continue
        kind, topic = READY_ENDPOINT[name]
        infos = (monitor.get_subscriptions_info_by_topic(topic) if kind == "subscription"
                 else monitor.get_publishers_info_by_topic(topic))
        if any(i.node_name == name for i in infos):
            if ready_s is not None:
                ready_s[name] = now_s
        else:
            ready = False
    return ready


def start_order(wanted: list[str], isolate: bool) -> list[tuple[list[str], bool]]:
    """The waves of a session's start, each (nodes, composed in one process) and started once the last wave is
    discovered: the readers of the server's outputs before the server, the server before the camera."""
    if not isolate:
        alone = [n for n in wanted if n not in COMPOSED]
        together = [n for n in COMPOSED if n in wanted]
        return [(group, composed) for group, composed in ((alone, False), (together, True)) if group]
    waves = [[n for n in wanted if n not in (MDE_SERVER, SCENE_PUBLISHER)],
             [n for n in wanted if n == MDE_SERVER], [n for n in wanted if n == SCENE_PUBLISHER]]
    return [(group, False) for group in waves if group]


def check_running(procs: list[NodeProcess], deadline: float, opts: SessionOptions, doing: str = "") -> None:
    """SessionError if a node died or the session ran out of time."""
    dead = [p for p in procs if p.popen.poll() is not None]
    if dead:
        p = dead[0]
        raise SessionError(f"{p.label} exited with code {p.popen.returncode}: {p.last_lines()} "
                           f"(log: {p.log_path})")
    if time.monotonic() > deadline:
        what = f" ({doing})" if doing else ""
        raise SessionError(f"session did not finish within {opts.timeout_s:.0f} s{what} (logs in {opts.log_dir})")


def run_session(opts: SessionOptions, on_snapshot: Callable[[IterationSnapshot], None],
                log: Callable[[str], None] = print) -> tuple[SessionMonitor, dict]:
    """Run the graph until the planner reports done; return the monitor (its record) and timing.

    A stop signal (STOP_SIGNALS) raises SessionInterrupted carrying the monitor and timing so far, after the
    nodes were stopped; under ``keep_alive`` it is the normal end, named in ``timing['kept_alive_until']``. A node
    that dies while the graph is kept alive is reported in ``timing['node_died']`` (the results are complete by then).
    """
    if opts.bag.exists():
        raise ProbeMDEError(f"bag '{opts.bag}' already exists; choose another --bag or remove it")
    opts.log_dir.mkdir(parents=True, exist_ok=True)
    opts.bag.parent.mkdir(parents=True, exist_ok=True)
    wanted = session_nodes(opts)
    params = node_params(opts)
    # Ctrl-C only sets a flag, turned into KeyboardInterrupt between spins: raised inside rclpy it can leave
    # half-built tasks whose __del__ prints a traceback
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    interrupted = threading.Event()
    received: list[int] = []

    def on_signal(signum: int, frame) -> None:
        received.append(signum)
        interrupted.set()

    previous_handlers = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}

    def spin(timeout_s: float) -> None:
        rclpy.spin_once(monitor, timeout_sec=timeout_s)
        if interrupted.is_set():
            raise SessionInterrupted(received[0])

    monitor = SessionMonitor(on_snapshot, expect_ground_truth=opts.sim_camera, image_transport=opts.image_transport)
    procs: list[NodeProcess] = []
    t_start = time.perf_counter()
    timing = {}
    try:
        deadline = time.monotonic() + opts.timeout_s
        # readers of the ensemble's outputs first, then the ensemble, then the camera: no reader, above all not
        # the recorder, misses the first prediction or the first targets for want of a matched writer. The server
        # also holds its first prediction until its readers are matched (first_readers), whatever the timing.
        # (All nodes at once started in ~8 s but a bag once missed the planner's first batch of targets.)
        # Composed, the recorder comes first and the container builds its nodes in that order.
        ready_s: dict[str, float] = {}
        for group, composed in start_order(wanted, opts.isolate):
            if composed:
                procs.append(start_container(group, params, opts.log_dir, opts.ros_args))
            else:
                procs.extend(start_node(name, params[name], opts.log_dir, opts.ros_args) for name in group)
            while not graph_ready(monitor, group, ready_s, time.perf_counter() - t_start):
                spin(0.05)
                check_running(procs, deadline, opts, f"waiting for {', '.join(group)} to start")
        first_prediction = None
        while not monitor.assembler.done:
            spin(0.05)
            if first_prediction is None and monitor.assembler.snapshots:
                first_prediction = time.perf_counter()
            check_running(procs, deadline, opts)
        t_done = time.perf_counter()
        settle = time.monotonic() + 1.0                       # let the recorder take the last messages
        while time.monotonic() < settle:
            spin(0.05)
        timing = {"session_s": t_done - t_start,
                  "startup_s": (first_prediction or t_done) - t_start, "loop_s": t_done - (first_prediction or t_done),
                  "node_ready_s": ready_s, **monitor.compute}
        if opts.keep_alive:
            log("graph kept alive for other stacks: Ctrl-C to stop")
            try:
                while all(p.popen.poll() is None for p in procs):
                    spin(0.2)
                dead = next(p for p in procs if p.popen.poll() is not None)
                timing["node_died"] = (f"{dead.label} exited with code {dead.popen.returncode} while the graph "
                                       f"was kept alive: {dead.last_lines()} (log: {dead.log_path})")
            except SessionInterrupted as exc:     # the normal end of --keep-alive: results are complete
                timing["kept_alive_until"] = exc.signal_name
    except SessionInterrupted as exc:
        exc.monitor = monitor
        exc.timing = {"session_s": time.perf_counter() - t_start, **monitor.compute}
        raise
    finally:
        stop_nodes(procs)
        monitor.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
    return monitor, timing
