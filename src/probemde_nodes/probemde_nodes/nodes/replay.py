"""Replay node: republishes a recorded bag's messages onto their original topics, as the raw CDR bytes
recorded, with the recorded timing scaled by a rate and each topic's recorded QoS (`probemde replay`).

rclpy is imported only once the bag has been checked, so a bad bag fails fast and without ROS.
"""
from __future__ import annotations

import importlib
import signal
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from probemde_core.wire.bag import (
    BagError,
    BagInfo,
    BagReading,
    PlaybackClock,
    QosProfile,
    bag_info,
    playback_qos,
    read_bag,
)
from probemde_core.wire.bag.allowlist import allowed_type, refused_note, shown
from probemde_core.wire.bag.bag_errors import BagDamagedWarning
from probemde_core.wire.contract import REPLAY
from probemde_core.errors import ProbeMDEError


@dataclass
class ReplayReport:
    """What one replay published."""

    bag: Path
    topics: list[str]
    counts: dict[str, int]         # messages published per topic
    loops: int
    wall_s: float
    skipped: int = 0               # messages lost in chunks found corrupt while reading (first loop)

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _message_class(type_name: str):
    """The rclpy class of an allowed type (``allowed_type``); only an allowlisted package's ``msg`` module is
    imported, never a module the bag names."""
    full = allowed_type(type_name)
    if full is None:
        raise ProbeMDEError(f"cannot replay {shown(type_name)}: not one of the allowed ROS 2 message packages")
    pkg, _, name = full.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise ProbeMDEError(f"cannot replay {full}: its Python message package '{pkg}' is not installed") from None


def _importable(type_name: str) -> bool:
    try:
        _message_class(type_name)
    except ProbeMDEError:
        return False
    return True


def _allowed_topics(info: BagInfo, chosen: list[str], log: Callable[[str], None]) -> list[str]:
    """The topics of ``chosen`` whose type is allowed; one warning line for each one left out."""
    kept = []
    for t in chosen:
        if allowed_type(info.topics[t].type_name) is None:
            log(f"warning: {refused_note(t, info.topics[t].type_name)}")
        else:
            kept.append(t)
    return kept


def _rclpy_qos(q: QosProfile):
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    kw = dict(history=HistoryPolicy[q.history.upper()], depth=q.depth,
              reliability=ReliabilityPolicy[q.reliability.upper()],
              durability=DurabilityPolicy[q.durability.upper()],
              liveliness=LivelinessPolicy[q.liveliness.upper()],
              avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        ns = getattr(q, name + "_ns")
        if ns is not None:
            kw[name] = Duration(nanoseconds=ns)
    return QoSProfile(**kw)


def _sleep_until(t: float, tick: Callable[[], None] | None = None, period_s: float = 0.1) -> None:
    """Sleep until monotonic time ``t``, calling ``tick`` (the /clock publisher) every ``period_s`` meanwhile."""
    while True:
        if tick is not None:
            tick()
        left = t - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, period_s))


def _clock_publisher(node) -> Callable[[PlaybackClock], None]:
    """A function publishing the bag time of a playback clock on /clock (rosgraph_msgs/Clock, the clock QoS)."""
    from rosgraph_msgs.msg import Clock
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

    def publish(clock: PlaybackClock) -> None:
        ns = clock.bag_time_ns(time.monotonic())
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        pub.publish(msg)

    return publish


def _catch_sigint():
    """Make SIGINT raise KeyboardInterrupt in this (main) thread; the previous handler, or None off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGINT, signal.default_int_handler)


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)


def _report_damage(reading: BagReading, counts: dict[str, int], log: Callable[[str], None]) -> int:
    """Log the corrupt chunks one pass over the bag skipped; BagError if they left nothing to publish."""
    if reading.note and not any(counts.values()):
        raise BagError(f"nothing to replay: {reading.note}")
    if reading.note:
        log(f"warning: {reading.note}")
    return reading.skipped_messages


def replay_bag(bag: Path, *, rate: float = 1.0, topics: list[str] | None = None, loop: bool = False,
               delay: float = 0.5, wait_for_subscribers: float = 0.0, log: Callable[[str], None] = _stderr,
               progress: Callable[[int, str], Any] | None = None, clock_hz: float = 0.0) -> ReplayReport:
    """Publish every message of ``bag`` (of ``topics``; all by default) with its recorded timing divided by
    ``rate``, again and again with ``loop`` until Ctrl-C (KeyboardInterrupt, re-raised after the node is shut down).
    With ``clock_hz`` > 0 the bag's time goes out on /clock that often (``ros2 bag play --clock``), for nodes run
    with ``use_sim_time``.

    Only topics of an allowed message type are published (``allowed_type``); each other one is skipped with a
    warning, and nothing a bag names is imported. ``log`` gets the warnings (a skipped topic, a truncated or
    damaged bag, an interrupted replay); ``progress(total, desc)`` makes a bar with update(n) and close().
    BagError if nothing is left to publish.
    """
    info = bag_info(bag)
    if info.damaged:
        log(f"warning: {info.note}")
    if info.message_count == 0:
        raise BagError(f"bag '{bag}' holds no messages")
    chosen = _allowed_topics(info, info.select(topics), log)
    if topics is None:              # everything: leave out what this Python cannot publish (e.g. /tf: no tf2_msgs)
        missing = [t for t in chosen if not _importable(info.topics[t].type_name)]
        if missing:
            log(f"not replaying {', '.join(missing)}: no Python message package for "
                f"{', '.join(sorted({info.topics[t].type_name for t in missing}))} is installed")
        chosen = [t for t in chosen if t not in missing]
    if not chosen:
        raise BagError(f"nothing to replay: no topic of bag '{bag}' has a message type that can be published")
    classes = {t: _message_class(info.topics[t].type_name) for t in chosen}
    total = sum(info.topics[t].message_count for t in chosen)

    import rclpy
    from rclpy.duration import Duration
    from rclpy.signals import SignalHandlerOptions

    # Python's own Ctrl-C handling (KeyboardInterrupt), so the loop below stops where it is and
    # the finally block shuts the node down; the CLI turns the interrupt into exit status 130. Installed
    # explicitly, as rclpy does for nodes: a process started with SIGINT ignored (a background job of a
    # non-interactive shell) would otherwise never stop on Ctrl-C or on `ros2 launch`'s SIGINT.
    previous = _catch_sigint()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = None
    counts = {t: 0 for t in chosen}
    loops = skipped = 0
    start = time.monotonic()
    try:
        node = rclpy.create_node(REPLAY)
        pubs = {t: node.create_publisher(classes[t], t, _rclpy_qos(playback_qos(info.topics[t].qos)))
                for t in chosen}
        tick = _clock_publisher(node) if clock_hz > 0 else None
        deadline = time.monotonic() + wait_for_subscribers
        while wait_for_subscribers and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in pubs.values()):
                break
            time.sleep(0.05)
        time.sleep(delay)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagDamagedWarning)     # said through log, once
            while True:
                loops += 1
                clock = None
                bar = progress(total, f"replay x{rate:g}" + (f" loop {loops}" if loop else "")) if progress else None
                reading = read_bag(bag, topics=chosen, info=info)
                for msg in reading:
                    if clock is None:
                        clock = PlaybackClock(rate, msg.log_time_ns, time.monotonic())
                    _sleep_until(clock.due_s(msg.log_time_ns), tick and (lambda c=clock: tick(c)),
                                 1.0 / clock_hz if clock_hz > 0 else 0.1)
                    pubs[msg.topic].publish(msg.data)         # raw CDR bytes: no (de)serialisation
                    counts[msg.topic] += 1
                    if bar is not None:
                        bar.update(1)
                if bar is not None:
                    bar.close()
                if loops == 1:
                    skipped = _report_damage(reading, counts, log)
                if not loop:
                    break
        for p in pubs.values():                               # let reliable readers receive the tail
            p.wait_for_all_acked(Duration(seconds=2.0))
    except KeyboardInterrupt:
        log(f"stopped after {sum(counts.values())} messages")
        raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return ReplayReport(bag=bag, topics=chosen, counts=counts, loops=loops, wall_s=time.monotonic() - start,
                        skipped=skipped)


def main(argv: list[str] | None = None) -> int:
    """`python -m probemde_nodes.nodes.replay BAG ...` is `probemde replay BAG ...`."""
    from ..cli import main as cli_main
    return cli_main(["replay", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
