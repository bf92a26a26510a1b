"""Helpers for tests over real DDS: an isolated ROS domain, node processes, and spinning until a condition."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
import torch
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from probemde_core.checkpoint import save_checkpoint, write_ensemble_index
from probemde_core.sparse import DEPTH_ENCODING
from probemde_core.unet import DepthUNet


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


def tiny_ensemble(path: Path, resolution=(32, 32), members: int = 3) -> Path:
    """A small randomly initialised ensemble (+ RGB-only model) saved as real checkpoints."""
    path.mkdir(parents=True, exist_ok=True)
    stems = []
    for i in range(members + 1):
        torch.manual_seed(i)
        model = DepthUNet((4, 8, 8), sparse_channels=4, init_log_depth=math.log(0.04))
        stem = f"member{i}" if i < members else "rgb_only"
        save_checkpoint(path / stem, model, {"resolution": list(resolution), "depth_encoding": DEPTH_ENCODING,
                                             "seed": i})
        stems.append(stem)
    write_ensemble_index(path, stems[:members], stems[members], {})
    return path
