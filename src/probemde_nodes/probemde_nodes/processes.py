"""The graph's nodes as child processes, each on its own or several composed in one (probemde_nodes.container):
their command lines, start-up with a log file each, and an orderly stop (SIGINT in reverse start order, SIGKILL
after a timeout)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import yaml

from probemde_core.config import config_dir
from probemde_core.wire.contract import NODES, OPTIONAL_NODES

from .node_util import PARENT_PID_ENV


@dataclass
class NodeProcess:
    name: str
    popen: subprocess.Popen
    log_path: Path
    composed: tuple[str, ...] = ()      # the nodes of a container, in build order

    @property
    def label(self) -> str:
        """How messages name it: "node 'mde_server'", or "the container of probe_planner, mde_server"."""
        return f"the container of {', '.join(self.composed)}" if self.composed else f"node '{self.name}'"

    def last_lines(self, n: int = 3) -> str:
        try:
            lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return " | ".join(lines[-n:])


def node_command(name: str, params: dict, ros_args: Sequence[str] = ()) -> list[str]:
    """The command line of one node of the contract's NODES: its module, config/<name>.yaml, -p overrides, then
    the user's ``ros_args`` (ros_args.check_ros_args). The overrides name the node (-p name:key:=value): rcl keeps
    them in the config file's section, where a later value wins, so the user's files and -p override them."""
    if name not in NODES + OPTIONAL_NODES:
        raise ValueError(f"unknown node '{name}' (expected one of {', '.join(NODES + OPTIONAL_NODES)})")
    cmd = [sys.executable, "-m", f"probemde_nodes.nodes.{name}", "--ros-args"]
    params_file = config_dir() / f"{name}.yaml"
    if params_file.is_file():
        cmd += ["--params-file", str(params_file)]
    for key, value in params.items():
        cmd += ["-p", f"{name}:{key}:={param_text(value)}"]
    return cmd + list(ros_args)


def param_text(value) -> str:
    """A parameter value as `-p key:=VALUE` text, which ROS reads as YAML: strings single-quoted (so a path like
    '123' or 'true' stays a string), lists element by element, numbers and booleans as they are."""
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(param_text(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def container_command(names: list[str], params: dict[str, dict], log_dir: Path,
                      ros_args: Sequence[str] = ()) -> list[str]:
    """The command line of a container running ``names`` (in that order): each node's config/<name>.yaml, then
    ``params`` (node -> overrides) as one params file with a section per node, written to ``log_dir``, then the
    user's ``ros_args`` (their params files override both)."""
    unknown = [n for n in names if n not in NODES + OPTIONAL_NODES]
    if unknown:
        raise ValueError(f"unknown node(s) {', '.join(unknown)} (expected {', '.join(NODES + OPTIONAL_NODES)})")
    cmd = [sys.executable, "-m", "probemde_nodes.container", *names, "--ros-args"]
    for name in names:
        if (config_dir() / f"{name}.yaml").is_file():
            cmd += ["--params-file", str(config_dir() / f"{name}.yaml")]
    overrides = {n: {"ros__parameters": dict(params.get(n, {}))} for n in names if params.get(n)}
    if overrides:
        path = log_dir / "container_params.yaml"
        path.write_text(yaml.dump(overrides, Dumper=_PlainDumper, sort_keys=False))
        cmd += ["--params-file", str(path)]
    return cmd + list(ros_args)


class _PlainDumper(yaml.SafeDumper):
    """YAML without anchors and aliases (rcl's params-file parser refuses them; nodes may share a list value)."""

    def ignore_aliases(self, data) -> bool:
        return True


def start_node(name: str, params: dict, log_dir: Path, ros_args: Sequence[str] = ()) -> NodeProcess:
    """One node in its own process, logging to log_dir/<name>.log."""
    return _start(name, node_command(name, params, ros_args), log_dir / f"{name}.log")


def start_container(names: list[str], params: dict[str, dict], log_dir: Path,
                    ros_args: Sequence[str] = ()) -> NodeProcess:
    """The nodes ``names`` composed in one process (built in that order), logging to log_dir/container.log."""
    proc = _start("container", container_command(names, params, log_dir, ros_args), log_dir / "container.log")
    proc.composed = tuple(names)
    return proc


def _start(name: str, cmd: list[str], log_path: Path) -> NodeProcess:
    log = open(log_path, "w")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_PID_ENV: str(os.getpid())}   # it stops when we die
    popen = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                             start_new_session=True)   # Ctrl-C reaches us; we stop children in order
    log.close()
    return NodeProcess(name, popen, log_path)


def stop_nodes(procs: list[NodeProcess], timeout_s: float = 15.0) -> None:
    """SIGINT in reverse start order (recorder last), escalate to SIGKILL after ``timeout_s``."""
    for proc in reversed(procs):
        if proc.popen.poll() is None:
            proc.popen.send_signal(signal.SIGINT)
            try:
                proc.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait()
