"""What every ProbeMDE node shares: the rclpy QoS profiles of the contract's QoS kinds, declared parameters
with ranges, and main(). Topic names and types live in probemde_core.wire.contract (re-exported here)."""
from __future__ import annotations

import ctypes
import os
import re
import signal
import sys
import threading
import time
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from probemde_core.errors import ProbeMDEError
from probemde_core.plugins import load_plugins, plugin_names
from probemde_core.wire.contract import QOS_COMMAND, QOS_EVENT, QOS_LATCHED, QOS_PREDICTION, QOS_STREAM, TOPIC_QOS, TOPICS
from probemde_core.wire.contract import TOPIC_TYPES as TOPIC_TYPE_NAMES

__all__ = ["STREAM_QOS", "PREDICTION_QOS", "LATCHED_QOS", "STATUS_READER_QOS", "EVENT_QOS", "COMMAND_QOS",
           "CAMERA_READER_QOS", "LATEST_FRAME_QOS", "QOS_PROFILES", "TOPICS", "TOPIC_TYPES", "topic_qos",
           "camera_reader_qos", "recording_qos", "message_class", "declare", "declare_arm_configs",
           "declare_crtk_namespaces", "check_precision", "PRECISION_HELP", "Diagnostics",
           "OK", "WARN", "ERROR", "Throttled", "run_node", "run_nodes"]

#: images, depth, camera info, clouds: reliable with a small queue (reliable and best-effort readers match)
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: the MDE server's outputs: as STREAM_QOS, but a late joiner (recorder, monitor, planner) still gets the
#: last prediction; volatile subscribers of other stacks match it too
PREDICTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: scene description and session status: late joiners get the last value
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: reading status: every node publishes there, so a reader keeps many samples, not the last one only
STATUS_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: measurements and probe targets: every message matters, keep a few
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: probe targets: reliable, volatile (a late or restarted arm driver gets no stale batch)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: reading a camera: best-effort, which matches best-effort (sensor-data, most drivers) and reliable publishers
CAMERA_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.BEST_EFFORT,
                               durability=DurabilityPolicy.VOLATILE)
#: the MDE server's image reader: as CAMERA_READER_QOS, but only the newest frame waits while it predicts, so a
#: fast camera never builds a queue of stale frames (it predicts on the latest one; the others are dropped)
LATEST_FRAME_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)

#: contract QoS kind -> the profile its publishers offer
QOS_PROFILES: dict[str, QoSProfile] = {QOS_STREAM: STREAM_QOS, QOS_PREDICTION: PREDICTION_QOS, QOS_LATCHED: LATCHED_QOS,
                                       QOS_EVENT: EVENT_QOS, QOS_COMMAND: COMMAND_QOS}
#: topics a camera driver publishes: their readers accept either reliability
CAMERA_TOPICS = (TOPICS["image"], TOPICS["camera_info"], TOPICS["image_compressed"])


def topic_qos(topic: str) -> QoSProfile:
    """The QoS the contract says publishers of ``topic`` offer; its readers subscribe with it too."""
    return QOS_PROFILES[TOPIC_QOS[topic]]


def camera_reader_qos(topic: str) -> QoSProfile:
    """The QoS a node reads ``topic`` with: best-effort for the camera's topics (any driver matches), else the
    contract's."""
    return CAMERA_READER_QOS if topic in CAMERA_TOPICS else topic_qos(topic)


#: every topic of a session: (ROS type name, QoS its publisher offers), derived from probemde_core.wire.contract
TOPIC_TYPES: dict[str, tuple[str, QoSProfile]] = {topic: (type_name, topic_qos(topic))
                                                  for topic, type_name in TOPIC_TYPE_NAMES.items()}


def recording_qos(offered: QoSProfile) -> QoSProfile:
    """A reader QoS compatible with ``offered`` that queues deeply, so a busy recorder loses nothing."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(offered.depth, 200),
                      reliability=offered.reliability, durability=offered.durability)


def message_class(type_name: str):
    """The Python message class of 'pkg/msg/Type'."""
    pkg, _, name = type_name.split("/")
    module = __import__(f"{pkg}.msg", fromlist=[name])
    return getattr(module, name)


def declare(node: Node, name: str, default: Any, description: str,
            value_range: tuple[float, float] | None = None, read_only: bool = True) -> Any:
    """Declare a parameter with a description (and a numeric range) and return its value. Read-only unless
    the node acts on a change: the nodes read their parameters once, so a runtime change is refused, not ignored."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        lo, hi = value_range
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"range given for non-numeric parameter {name}")
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return node.declare_parameter(name, default, desc).value


#: the ``precision`` parameter's description (the MDE server's and the planner's ensembles)
PRECISION_HELP = ("float precision of the ensemble: auto (bf16 where the CPU has it natively, else fp32), fp32, bf16, "
                  "or portable (fp32 with the CPU kernels pinned: the same numbers on any x86 CPU; needs "
                  "ATEN_CPU_CAPABILITY=default MKL_CBWR=COMPATIBLE in the environment, as probemde session "
                  "--precision portable sets)")


def check_precision(precision: str) -> str:
    """``precision`` if it is one of precision.PRECISIONS, else a ProbeMDEError that names the accepted ones."""
    from probemde_core.precision import PRECISIONS

    if precision not in PRECISIONS:
        raise ProbeMDEError(f"precision '{precision}' is not one of {', '.join(PRECISIONS)}")
    return precision


def declare_crtk_namespaces(node: Node, cfgs: list) -> list[str]:
    """Each arm's CRTK namespace (parameter ``namespaces``, default /ves/<arm name>), one per arm config."""
    from probemde_core.wire.crtk import default_namespace

    namespaces = list(declare(node, "namespaces", [default_namespace(c.name) for c in cfgs],
                              "CRTK namespace of each arm, in the order of arm_configs (e.g. /ves/right)"))
    if len(namespaces) != len(cfgs):
        raise ProbeMDEError(f"{len(namespaces)} namespaces for {len(cfgs)} arms (arm_configs)")
    return namespaces


def declare_arm_configs(node: Node, purpose: str) -> list[str]:
    """The arm parameter files (config/) a node uses: parameter ``arm_configs`` (default: every arm of the system)."""
    from probemde_core.arm.arm_config import DEFAULT_ARMS

    return list(declare(node, "arm_configs", list(DEFAULT_ARMS),
                        f"arm parameter files in config/, one per arm: {purpose}"))


def declare_sanity_limits(node: Node, prefix: str, what: str, consequence: str) -> dict[str, float]:
    """The two map-sanity limits (model.map_sanity.MapSanityLimits) as parameters ``<prefix>max_touch_residual`` and
    ``<prefix>max_u_ratio``: keyword arguments of MapSanityLimits or TissueMapLimits. ``what`` names the map, and
    ``consequence`` says what happens to one beyond a limit."""
    from probemde_core.model.map_sanity import MapSanityLimits

    d = MapSanityLimits()
    return {"max_touch_residual": declare(node, f"{prefix}max_touch_residual", d.max_touch_residual,
                                          f"{what} whose median |ln predicted - ln touched depth| over its touched "
                                          f"pixels exceeds this {consequence}", (1e-6, 1e3)),
            "max_u_ratio": declare(node, f"{prefix}max_u_ratio", d.max_u_ratio, f"{what} whose U_total exceeds this "
                                   f"times that of the same image without touches {consequence}", (1e-6, 1e12))}


OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class Diagnostics:
    """A node's health on /diagnostics, as diagnostic_updater publishes it: ``check()`` gives (level, reason),
    sent every ``period_s`` and at once on ``update()`` when it changed."""

    def __init__(self, node: Node, check: Callable[[], tuple[bytes, str]], period_s: float = 1.0) -> None:
        self.node, self.check, self.last = node, check, None
        self.pub = node.create_publisher(DiagnosticArray, TOPICS["diagnostics"], topic_qos(TOPICS["diagnostics"]))
        node.create_timer(period_s, self.publish)

    def update(self) -> None:
        status = self.check()
        if status != self.last:
            self.publish(status)

    def publish(self, status: tuple[bytes, str] | None = None) -> None:
        level, message = self.last = status if status is not None else self.check()
        name = self.node.get_name()
        msg = DiagnosticArray(status=[DiagnosticStatus(level=level, name=f"probemde/{name}", message=message,
                                                       hardware_id=name)])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)


class Throttled:
    """One log line per cause per ``interval_s``, the repeats held back meanwhile counted on the next line
    ("... (37 more in 5 s)"): a flood of bad messages must not flood the log. A line's cause is its text with
    numbers and quoted values masked (the same problem with other values), unless the caller names one. ``log``
    is e.g. ``node.get_logger().warning``; ``clock`` gives seconds."""

    #: causes remembered at most (the oldest is forgotten first)
    MAX_CAUSES = 256
    #: what a cause leaves out of a line: quoted values and numbers
    VALUES = re.compile(r"'[^']*'|\"[^\"]*\"|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")

    def __init__(self, log: Callable[[str], None], interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        owner = getattr(log, "__self__", None)
        if isinstance(owner, rclpy.impl.rcutils_logger.RcutilsLogger):
            # rclpy refuses a second severity from one call site of one logger object (ValueError, which killed
            # nodes holding Throttled(logger.warning) and Throttled(logger.error)): a logger object of its own
            log = getattr(rclpy.logging.get_logger(owner.name), log.__name__)
        self.log, self.interval_s, self.clock = log, float(interval_s), clock
        self.causes: dict[str, tuple[float, int]] = {}     # cause -> (time of its last line, repeats since)
        self.lock = threading.Lock()                       # callbacks of several threads may share one

    def cause_of(self, message: str) -> str:
        return self.VALUES.sub("#", message)

    def __call__(self, message: str, cause: str | None = None) -> bool:
        """Log ``message`` unless its cause was logged less than ``interval_s`` ago; True if it was logged."""
        cause = self.cause_of(message) if cause is None else cause
        with self.lock:
            now = self.clock()
            last = self.causes.get(cause)
            if last is not None and now - last[0] < self.interval_s:
                self.causes[cause] = (last[0], last[1] + 1)
                return False
            if last is not None and last[1]:
                message += f" ({last[1]} more in {now - last[0]:.0f} s)"
            self.causes.pop(cause, None)
            self.causes[cause] = (now, 0)                  # (re)inserted last: dicts keep insertion order
            while len(self.causes) > self.MAX_CAUSES:
                del self.causes[next(iter(self.causes))]
        self.log(message)
        return True


#: Environment variable with the pid of the session that started a node: the node then stops when it dies.
PARENT_PID_ENV = "PROBEMDE_PARENT_PID"
_PR_SET_PDEATHSIG = 1


#: how long a node whose session died may take for its orderly stop before it exits anyway [s]
ORPHAN_GRACE_S = 20.0


def exit_when_orphaned(parent: int, grace_s: float = ORPHAN_GRACE_S, poll_s: float = 0.5) -> threading.Thread:
    """A daemon thread that ends this process if ``parent`` died and the orderly stop has not ended it within
    ``grace_s``: a node hung in its shutdown (e.g. DDS waiting on a killed peer) must not outlive its session."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        time.sleep(grace_s)
        print(f"[probemde] session (pid {parent}) gone and no orderly stop within {grace_s:g} s: exiting",
              file=sys.stderr, flush=True)
        os._exit(1)

    thread = threading.Thread(target=watch, name="exit_when_orphaned", daemon=True)
    thread.start()
    return thread


def stop_with_parent() -> bool:
    """If started by a session ($PROBEMDE_PARENT_PID), ask Linux to send this process SIGINT -- its orderly stop,
    which finalises a bag -- when that parent dies, even by SIGKILL, and exit anyway if that stop hangs
    (exit_when_orphaned). False if the parent is already gone."""
    parent = os.environ.get(PARENT_PID_ENV, "")
    if not parent.isdigit():
        return True
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGINT), 0, 0, 0)
    if os.getppid() != int(parent):         # checked after the request: the parent may have died before it
        return False
    exit_when_orphaned(int(parent))
    return True


def _ignore_signal(signum: int, frame: object) -> None:
    """The nodes' Python-level SIGINT handler, which does nothing: rclpy's handler, which runs first, stops the
    spin; without this one Python would raise KeyboardInterrupt as well. An interrupt already pending when it is
    installed is dropped silently (with SIG_IGN Python reports it as 'ignored due to race condition')."""


def _drop_interrupts_in_finalisers(unraisable: Any) -> None:
    """sys.unraisablehook: a KeyboardInterrupt that lands in a finaliser (e.g. rclpy's Future.__del__; from a SIGINT
    before the nodes' handler was in place) is a stop, not an error to print with a traceback; anything else is
    reported as Python reports it."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt) or _sigint_ignored_by_race(unraisable.exc_value):
        return
    sys.__unraisablehook__(unraisable)


def _sigint_ignored_by_race(exc: BaseException | None) -> bool:
    """Whether ``exc`` is Python's report of a SIGINT that came just as its handler became SIG_IGN (at the end of a
    node's stop): that stop, not an error."""
    return isinstance(exc, OSError) and str(exc) == f"Signal {int(signal.SIGINT)} ignored due to race condition"


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Spin one node until Ctrl-C or an external shutdown, then shut down cleanly (ros2/examples style)."""
    return run_nodes({"probemde": factory}, args)


def run_nodes(factories: dict[str, Callable[[], Node]], args: list[str] | None = None) -> int:
    """Build the nodes in order (name -> factory) and spin them in this process until Ctrl-C or an external
    shutdown, then destroy them in reverse order. Several nodes share a MultiThreadedExecutor, as in a ROS 2
    component container: each node's callbacks stay serialised (its default callback group), the nodes run
    side by side (torch and the compiled field release the GIL)."""
    if not stop_with_parent():
        return 1
    try:
        load_plugins(plugin_names())     # the session's plug-ins (PROBEMDE_PLUGINS): their planners, sensors, scenes
    except ProbeMDEError as exc:
        print(f"[probemde] fatal: {exc}", file=sys.stderr)
        return 1
    sys.unraisablehook = _drop_interrupts_in_finalisers
    try:
        return _spin_and_destroy(factories, args)
    except KeyboardInterrupt:   # a SIGINT's late second interrupt (below); the nodes were still destroyed
        return 0


def _spin_and_destroy(factories: dict[str, Callable[[], Node]], args: list[str] | None) -> int:
    """run_nodes' body. A SIGINT stops the spin through rclpy, which shuts the context down (spin then raises
    ExternalShutdownException, or RCLError if the context died while it built its wait set) and then calls the
    Python handler installed before it: a no-op here. With Python's own handler each SIGINT would also raise a
    KeyboardInterrupt at whatever bytecode came next -- in a finaliser, in sys.unraisablehook itself, or in the
    shutdown that finalises a bag."""
    nodes: list[Node] = []
    executor = None
    building, initialised = "probemde", False
    try:
        signal.signal(signal.SIGINT, _ignore_signal)     # before rclpy.init, which chains its handler to this one
        rclpy.init(args=args)           # inside: bad arguments (e.g. a params file rcl cannot parse) are one line
        initialised = True
        executor = SingleThreadedExecutor() if len(factories) == 1 else MultiThreadedExecutor(len(factories) + 1)
        for building, factory in factories.items():
            nodes.append(factory())
            executor.add_node(nodes[-1])
        building = "probemde" if len(nodes) != 1 else nodes[0].get_name()
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # a node that cannot start says why in one line, for the session to report
        if not initialised or rclpy.ok():   # (not when a signal shut the context down under us: a stop)
            print(f"[{building}] fatal: {exc}", file=sys.stderr)
            return 1
    finally:
        # a SIGINT before the no-op handler was in place must not cut the shutdown short -- the recorder finalises
        # its bag in destroy_node: until the handler is in place (again) each interrupt is caught
        while True:
            try:
                signal.signal(signal.SIGINT, _ignore_signal)
                break
            except KeyboardInterrupt:
                continue
        for node in reversed(nodes):
            executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
        # the stop is done and the process exits: Python gives its own handlers back to the default as it does,
        # so a SIGINT then (one more Ctrl-C) would end it as killed by the signal; an ignored one stays ignored
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return 0
