"""`probemde replay`: republish a recorded bag onto live ROS 2 topics with its original timing."""
from __future__ import annotations

import argparse
import importlib
import sys
import time
import warnings
from pathlib import Path

from probemde_core.bag import (
    BagError,
    PlaybackClock,
    QosProfile,
    bag_info,
    normalize_type_name,
    playback_qos,
    read_bag,
)
from probemde_core.bag.errors import BagTruncatedWarning
from probemde_core.errors import ProbeMDEError
from probemde_core.io_utils import write_json

from .common import add_json_option, non_negative_float, positive_float, progress


def register(sub) -> None:
    p = sub.add_parser(
        "replay", help="republish a recorded bag onto ROS 2 topics",
        description="Publish every message of a bag (a rosbag2 directory or a .mcap file, e.g. from "
                    "'probemde session') onto its original topic, with the recorded timing scaled by --rate and "
                    "each topic's recorded QoS, so another stack can subscribe to /probemde/depth from a "
                    "recording. Honours ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE. Ctrl-C stops.")
    p.add_argument("bag", type=Path, metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--rate", type=positive_float, default=1.0,
                   help="playback speed factor: 2 plays twice as fast, 0.5 half as fast (default: 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", default=None,
                   help="replay only these topics (default: every topic in the bag)")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument("--delay", type=non_negative_float, default=0.5, metavar="SECONDS",
                   help="wait this long after creating the publishers so subscribers discover them (default: 0.5)")
    p.add_argument("--wait-for-subscribers", type=non_negative_float, default=0.0, metavar="SECONDS",
                   help="before starting, wait up to SECONDS until every replayed topic has a subscriber "
                        "(default: 0, do not wait)")
    add_json_option(p)
    p.set_defaults(func=run)


def _message_class(type_name: str):
    pkg, ns, name = normalize_type_name(type_name).split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError):
        raise ProbeMDEError(f"cannot replay {type_name}: its Python message package '{pkg}' is not installed") from None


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


def _sleep_until(t: float) -> None:
    while True:
        left = t - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.1))


def run(args: argparse.Namespace) -> int:
    info = bag_info(args.bag)
    if info.truncated:
        print(f"probemde replay: warning: {info.note}", file=sys.stderr)
    if info.message_count == 0:
        raise BagError(f"bag '{args.bag}' holds no messages")
    chosen = info.select(args.topics)
    classes = {t: _message_class(info.topics[t].type_name) for t in chosen}
    total = sum(info.topics[t].message_count for t in chosen)

    import rclpy
    from rclpy.duration import Duration
    from rclpy.signals import SignalHandlerOptions

    # Python's own Ctrl-C handling (KeyboardInterrupt), so the loop below stops where it is and
    # the finally block shuts the node down; the CLI turns the interrupt into exit status 130.
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = None
    counts = {t: 0 for t in chosen}
    loops = 0
    start = time.monotonic()
    try:
        node = rclpy.create_node("probemde_replay")
        pubs = {t: node.create_publisher(classes[t], t, _rclpy_qos(playback_qos(info.topics[t].qos)))
                for t in chosen}
        deadline = time.monotonic() + args.wait_for_subscribers
        while args.wait_for_subscribers and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in pubs.values()):
                break
            time.sleep(0.05)
        time.sleep(args.delay)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)   # already said once above
            while True:
                loops += 1
                clock = None
                bar = progress(total=total, desc=f"replay x{args.rate:g}" + (f" loop {loops}" if args.loop else ""),
                               unit="msg")
                for msg in read_bag(args.bag, topics=chosen, info=info):
                    if clock is None:
                        clock = PlaybackClock(args.rate, msg.log_time_ns, time.monotonic())
                    _sleep_until(clock.due_s(msg.log_time_ns))
                    pubs[msg.topic].publish(msg.data)         # raw CDR bytes: no (de)serialisation
                    counts[msg.topic] += 1
                    bar.update(1)
                bar.close()
                if not args.loop:
                    break
        for p in pubs.values():                               # let reliable readers receive the tail
            p.wait_for_all_acked(Duration(seconds=2.0))
    except KeyboardInterrupt:
        print(f"probemde replay: stopped after {sum(counts.values())} messages", file=sys.stderr)
        raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    wall = time.monotonic() - start
    n = sum(counts.values())
    print(f"replayed {n} messages on {len(chosen)} topics from {args.bag} in {wall:.1f} s (rate {args.rate:g})")
    if args.json:
        write_json(args.json, {"bag": str(args.bag), "rate": args.rate, "loops": loops, "wall_s": wall,
                               "published": counts, "message_count": n})
    return 0
