"""A session's own ROS arguments (`probemde session ... --ros-args --params-file FILE -p node:name:=value -r
from:=to`): split off the command line before argparse sees it, checked before any node starts, and passed to
every node process and the container after the package's config files, so they override them. No rclpy here: the
check runs at parse time."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import yaml

from probemde_core.errors import ProbeMDEError

#: options of --ros-args that take a value (rcl's), so their value is not mistaken for an option
VALUE_OPTIONS = ("--params-file", "-p", "--param", "-r", "--remap", "--log-level", "--log-config-file", "-e",
                 "--enclave")
#: a params-file section that applies to every node
WILDCARD = "/**"


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(the command line without its --ros-args blocks, their arguments): each block runs from ``--ros-args`` to a
    lone ``--`` or the end, as rcl reads it."""
    rest, ros, inside = [], [], False
    for a in argv:
        if a == "--ros-args":
            inside = True
        elif inside and a == "--":
            inside = False
        elif inside:
            ros.append(a)
        else:
            rest.append(a)
    return rest, ros


def check_ros_args(ros_args: Sequence[str]) -> list[str]:
    """``ros_args`` if they are fit to pass to every node of a session; ProbeMDEError in one line otherwise (an
    option without its value, a -p or -r without ``:=``, a params file that is missing, not YAML, or has a section
    that is no node of the graph)."""
    args = list(ros_args)
    for i, a in enumerate(args):
        if a not in VALUE_OPTIONS:
            continue
        if i + 1 >= len(args) or args[i + 1] in VALUE_OPTIONS:
            raise ProbeMDEError(f"--ros-args: {a} needs a value")
        value = args[i + 1]
        if a in ("-p", "--param", "-r", "--remap") and ":=" not in value:
            raise ProbeMDEError(f"--ros-args: {a} '{value}' is not NAME:=VALUE (e.g. {a} mde_server:device:=cpu)")
        if a == "--params-file":
            params_file_sections(Path(value))
    return args


def params_file_sections(path: Path) -> dict[str, dict]:
    """A ROS params file's sections (node name, or ``/**`` for every node -> its flat ros__parameters, keys joined
    with '.'); ProbeMDEError in one line if it is missing, not YAML, or a section is no node of the graph."""
    from probemde_core.wire.contract import NODES, OPTIONAL_NODES      # numpy and more: only for a params file

    known = NODES + OPTIONAL_NODES
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ProbeMDEError(f"--params-file '{path}': {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ProbeMDEError(f"--params-file '{path}' is not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict) or not data:
        raise ProbeMDEError(f"--params-file '{path}' must hold sections 'NODE: ros__parameters: ...' (NODE one of "
                            f"{', '.join(known)}, or {WILDCARD})")
    sections = {}
    for key, body in data.items():
        name = str(key) if str(key) == WILDCARD else str(key).lstrip("/")
        if name != WILDCARD and name not in known:
            raise ProbeMDEError(f"--params-file '{path}': section '{key}' is not a node of the session (expected "
                                f"one of {', '.join(known)}, or {WILDCARD})")
        if not isinstance(body, dict) or not isinstance(body.get("ros__parameters"), dict):
            raise ProbeMDEError(f"--params-file '{path}': section '{key}' must hold 'ros__parameters:' with the "
                                "node's parameters")
        sections[name] = _flat(body["ros__parameters"])
    return sections


def _flat(params: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in params.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out

