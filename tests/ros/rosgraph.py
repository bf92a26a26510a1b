"""Helpers for tests over real DDS (tests/ros): an isolated ROS domain, node processes, and spinning until a
condition. Helpers without ROS (e.g. ``tiny_ensemble``) are in tests/helpers.py."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


def isolate_domain() -> None:
    """A ROS domain of this test process alone, discovered on localhost only (inherited by children)."""
    os.environ["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def start_node(name: str, log_dir: Path, *params: str) -> subprocess.Popen:
    """Start probemde_nodes.nodes.<name> with `-p key:=value` parameters; output goes to <log_dir>/<name>.log."""
    cmd = [sys.executable, "-m", f"probemde_nodes.nodes.{name}", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    log = open(log_dir / f"{name}.log", "w")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def node_processes(parent: int) -> list[int]:
    """The pids of the node processes a session started: its children running a probemde_nodes.nodes module or
    the container of the composed nodes (probemde_nodes.container)."""
    out = subprocess.run(["pgrep", "-P", str(parent), "-f", r"probemde_nodes\.(nodes|container)"],
                         capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


#: a default (composed) session's node processes: the recorder, and the container of every other node
SESSION_PROCESSES = 2


def stop(*procs: subprocess.Popen, timeout: float = 10.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class Graph:
    """A test-side rclpy context with one executor; nodes added to it are spun by ``wait_for``."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def node(self, name: str):
        n = rclpy.create_node(name, context=self.context)
        self.executor.add_node(n)
        self.nodes.append(n)
        return n

    def wait_for(self, condition, timeout: float = 60.0, procs: tuple = ()) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            for p in procs:
                assert p.poll() is None, f"a node exited early with code {p.returncode}"
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def close(self) -> None:
        for n in self.nodes:
            n.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


def read_until(proc: subprocess.Popen, done, timeout: float = 300) -> list[str]:
    """Read the session's stdout line by line until ``done(lines)``; fail with what it printed otherwise."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    while not done(lines) and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
    assert done(lines), "".join(lines) + proc.stderr.read()
    return lines


def diagnostics_of(msgs: list, node: str) -> list:
    """The /diagnostics statuses one node published, oldest first."""
    return [st for m in msgs for st in m.status if st.name == f"probemde/{node}"]


def process_running(pid: int) -> bool:
    """The process exists and is not a zombie (dead, not yet reaped by whoever adopted it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False
