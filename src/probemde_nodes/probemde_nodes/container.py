"""Several ProbeMDE nodes in one process, as a ROS 2 component container runs components: the nodes stay
separate (own names, parameters, topics, callbacks), but torch, numba and rclpy load once and the nodes find
each other without network discovery, so a session starts about twice as fast on a small CPU.

    python -m probemde_nodes.container probe_planner arm_driver mde_server --ros-args --params-file F ...

Nodes are built in the order given. Parameters come as ROS params files with one section per node name (the
config/<name>.yaml files, then the session's overrides): a -p override would reach every node of the process.
"""
from __future__ import annotations

import importlib
import sys

from probemde_core.wire.contract import (ARM_DRIVER, FOXGLOVE_VIEW, MDE_SERVER, PROBE_PLANNER, SCENE_PUBLISHER,
                                     SESSION_RECORDER)

from .node_util import run_nodes

#: node name -> its Node class in the module probemde_nodes.nodes.<name>
NODE_CLASSES = {SESSION_RECORDER: "SessionRecorder", PROBE_PLANNER: "ProbePlanner", ARM_DRIVER: "ArmDriver",
                MDE_SERVER: "MDEServer", SCENE_PUBLISHER: "ScenePublisher", FOXGLOVE_VIEW: "FoxgloveView"}


def node_factory(name: str):
    """The Node class of one of the graph's nodes (imported on demand)."""
    if name not in NODE_CLASSES:
        raise ValueError(f"unknown node '{name}' (expected one of {', '.join(NODE_CLASSES)})")
    return getattr(importlib.import_module(f"probemde_nodes.nodes.{name}"), NODE_CLASSES[name])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    split = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    names, ros_args = argv[:split], argv[split:]
    if not names or len(set(names)) != len(names):
        print(f"usage: python -m probemde_nodes.container NODE [NODE ...] [--ros-args ...] with distinct nodes of "
              f"{', '.join(NODE_CLASSES)}; got {names}", file=sys.stderr)
        return 2
    try:
        factories = {name: node_factory(name) for name in names}
    except ValueError as exc:
        print(f"[container] {exc}", file=sys.stderr)
        return 2
    return run_nodes(factories, ["probemde_container", *ros_args])


if __name__ == "__main__":
    raise SystemExit(main())
