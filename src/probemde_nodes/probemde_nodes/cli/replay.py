"""`probemde replay`: republish a recorded bag onto live ROS 2 topics with its original timing.

The arguments only; the publishing node is probemde_nodes.nodes.replay."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from probemde_core.io_utils import write_json

from .common import add_json_option, non_negative_float, positive_float, progress


def register(sub) -> None:
    p = sub.add_parser(
        "replay", help="republish a recorded bag onto ROS 2 topics",
        description="Publish every message of a bag (a rosbag2 directory or a .mcap file, e.g. from "
                    "'probemde session') onto its original topic, with the recorded timing scaled by --rate and "
                    "each topic's recorded QoS, so another stack can subscribe to /probemde/depth from a "
                    "recording. Honours ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE. Ctrl-C stops. A damaged bag "
                    "(cut short, corrupt chunks or summary) is replayed as far as it can be read, with a 'warning:' "
                    "line saying what was skipped; 'probemde bag repair' makes a finished copy. A bag is data: "
                    "only topics whose message type is one of the installed ROS 2 message packages (common_interfaces, "
                    "builtin_interfaces, rosgraph_msgs, tf2_msgs) are published; any other is skipped with a "
                    "'warning:' line, and no module a bag names is ever imported.")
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
    p.add_argument("--clock", type=positive_float, nargs="?", const=40.0, default=0.0, metavar="HZ",
                   help="also publish the bag's time on /clock at HZ (default 40 when given, as ros2 bag play "
                        "--clock), for nodes run with use_sim_time")
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from probemde_nodes.nodes.replay import replay_bag   # rclpy only when a replay runs

    report = replay_bag(args.bag, rate=args.rate, topics=args.topics, loop=args.loop, delay=args.delay,
                        wait_for_subscribers=args.wait_for_subscribers,
                        log=lambda text: print(f"probemde replay: {text}", file=sys.stderr),
                        progress=lambda total, desc: progress(total=total, desc=desc, unit="msg"),
                        clock_hz=args.clock)
    n = report.message_count
    skipped = f", {report.skipped} skipped in corrupt chunks" if report.skipped else ""
    print(f"replayed {n} messages on {len(report.topics)} topics from {args.bag} in {report.wall_s:.1f} s "
          f"(rate {args.rate:g}){skipped}")
    if args.json:
        write_json(args.json, {"bag": str(args.bag), "rate": args.rate, "loops": report.loops,
                               "wall_s": report.wall_s, "published": report.counts, "message_count": n,
                               "skipped": report.skipped})
    return 0
