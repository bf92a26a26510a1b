"""`probemde eval`: the paper's metrics per iteration, recomputed from a session bag alone."""
from __future__ import annotations

import argparse
from pathlib import Path

from probemde_core.evaluation import assemble_bag
from probemde_core.io_utils import write_json
from probemde_core.session_record import TABLE_HEADER, metrics_line, results_doc


def register(sub) -> None:
    p = sub.add_parser(
        "eval", help="evaluate a recorded session bag",
        description="Recompute the eight depth metrics after every planning iteration from a session bag "
                    "(prediction vs the ground-truth topic), without a ROS runtime. The numbers equal what the "
                    "live `probemde session` printed.")
    p.add_argument("bag", type=Path, help="session bag (rosbag2 directory or .mcap file)")
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the results as JSON to PATH")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    assembler, info = assemble_bag(args.bag)
    if info.truncated:
        print(f"warning: {info.note}")
    print(f"bag {args.bag}: strategy {assembler.strategy}, {len(assembler.snapshots)} iterations")
    print(TABLE_HEADER)
    for snap in assembler.snapshots:
        print(metrics_line(snap))
    if args.json:
        doc = {**results_doc(assembler, {"bag": str(args.bag), "seed": assembler.seed, "source": "bag"}),
               "bag": str(args.bag)}
        write_json(args.json, doc)
    return 0
