"""The live view under load: many Foxglove clients connecting, subscribing and leaving.

This process plays a session: with the contract's QoS it publishes a rendered endoscope image (default 640x480),
its camera info, depth and variance (32FC1) and joint states at --rate Hz, and the robot description (the system
URDF, latched), to a ``foxglove_view`` process in a ROS domain of its own. First it checks the connection cap:
max_clients clients connect and stay, and one more must be refused (HTTP 503). Then --cycles clients on 127.0.0.1
connect, wait for the channels, subscribe to all of them, read nothing for --hold seconds (an idle client: the view
queues for it) and leave, --concurrent at a time (more than max_clients: the ones past the cap are refused and try
again). It reports the view process's RSS before the first client, its peak, and --settle seconds after the last
one left, the cycles served and the refusals, and the error lines of the view's log.

    python -m bench.live_view_load [--cycles 300] [--concurrent 10] [--hold 1] [--rate 10] [--size 640x480]
        [--max-clients 8] [--json PATH]
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

#: the WebSocket subprotocols Foxglove offers
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
#: log lines that are errors: the SDK's failed callbacks and panics, rclpy errors, Python tracebacks
ERROR_LINE = re.compile(r"Callback failed|panicked|Traceback|\[ERROR\]|\bERROR\b|fatal")
#: the only address the load comes from and goes to
LOOPBACK = "127.0.0.1"


def rss_mib(pid: int) -> float:
    """Resident set size of a process [MiB] (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


class PeakRSS:
    """Samples a process's RSS every ``period_s`` on a thread; ``peak`` is the largest seen."""

    def __init__(self, pid: int, period_s: float = 0.05) -> None:
        self.pid, self.peak, self.stopped = pid, rss_mib(pid), threading.Event()
        self.thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)
        self.thread.start()

    def _run(self, period_s: float) -> None:
        while not self.stopped.wait(period_s):
            try:
                self.peak = max(self.peak, rss_mib(self.pid))
            except (OSError, RuntimeError):
                return

    def stop(self) -> float:
        self.stopped.set()
        self.thread.join()
        return self.peak


async def subscribed_client(port: int, timeout_s: float = 30.0):
    """A client that connected, got the advertised channels and subscribed to all of them (it reads nothing
    more: messages queue for it); raises websockets' InvalidStatus if the view refused it."""
    import websockets

    ws = await websockets.connect(f"ws://{LOOPBACK}:{port}", subprotocols=SUBPROTOCOLS, max_size=None,
                                  open_timeout=timeout_s)
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                frame = await ws.recv()
                if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
                    channels = json.loads(frame)["channels"]
                    break
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i + 1, "channelId": c["id"]} for i, c in enumerate(channels)]}))
    except BaseException:
        await ws.close()
        raise
    return ws


def refused(exc: BaseException) -> bool:
    """Whether a failed connect was the view's refusal (HTTP 503)."""
    response = getattr(exc, "response", None)
    return getattr(response, "status_code", None) == 503


async def check_cap(port: int, max_clients: int) -> dict:
    """max_clients clients stay connected; the next one must be refused, and one is served again once they left."""
    held = [await subscribed_client(port) for _ in range(max_clients)]
    try:
        await subscribed_client(port)
        extra_refused = False
    except Exception as exc:
        if not refused(exc):
            raise
        extra_refused = True
    finally:
        for ws in held:
            await ws.close()
    for _ in range(100):                     # the view notices the closes a moment later
        try:
            await (await subscribed_client(port)).close()
            return {"cap_refused_extra": extra_refused, "served_after_cap": True}
        except Exception as exc:
            if not refused(exc):
                raise
            await asyncio.sleep(0.1)
    return {"cap_refused_extra": extra_refused, "served_after_cap": False}


async def load(port: int, cycles: int, concurrent: int, hold_s: float) -> dict:
    """``cycles`` connect/subscribe/idle/leave cycles, ``concurrent`` at a time; a refused client retries."""
    counts = {"served": 0, "refused": 0}
    todo = iter(range(cycles))

    async def worker() -> None:
        for _ in todo:
            while True:
                try:
                    ws = await subscribed_client(port)
                    break
                except Exception as exc:
                    if not refused(exc):
                        raise
                    counts["refused"] += 1
                    await asyncio.sleep(0.1)
            await asyncio.sleep(hold_s)
            await ws.close()
            counts["served"] += 1

    await asyncio.gather(*(worker() for _ in range(concurrent)))
    return counts


def wait_for_url(log: Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if "Foxglove live view on ws://" in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"foxglove_view exited ({proc.returncode}): {log.read_text()[-2000:]}")
        time.sleep(0.1)
    raise RuntimeError(f"foxglove_view did not start within {timeout_s:.0f} s: {log.read_text()[-2000:]}")


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def session_publisher(node, width: int, height: int, rate_hz: float) -> None:
    """Publishers of a session's topics on ``node``: camera, depth, variance, joint states at ``rate_hz``, the
    robot description latched."""
    from sensor_msgs.msg import CameraInfo, Image, JointState
    from std_msgs.msg import String

    from probemde_core.arm.arm_config import load_arm_configs
    from probemde_core.arm.urdf import joint_names, system_urdf
    from probemde_core.wire.contract import TOPICS
    from probemde_core.sim.scene import render_frame
    from probemde_core.sim.airway import AirwayScene
    from probemde_nodes.conversions import camera_info, header, numpy_to_image
    from probemde_nodes.node_util import topic_qos

    frame = render_frame(AirwayScene.from_seed(200000), width, height)
    depth = frame.depth.astype("float32")
    cfgs = load_arm_configs()
    names = [n for cfg in cfgs for n in joint_names(cfg)]

    def pub(key: str, cls):
        return node.create_publisher(cls, TOPICS[key], topic_qos(TOPICS[key]))

    pub("robot_description", String).publish(String(data=system_urdf(list(cfgs))))
    pubs = {k: pub(k, cls) for k, cls in (("image", Image), ("camera_info", CameraInfo), ("depth", Image),
                                          ("variance", Image), ("joint_states", JointState))}

    def publish() -> None:
        hdr = header(node.get_clock().now().to_msg())
        pubs["image"].publish(numpy_to_image(frame.rgb, "rgb8", hdr))
        pubs["camera_info"].publish(camera_info(frame.camera, hdr))
        pubs["depth"].publish(numpy_to_image(depth, "32FC1", hdr))
        pubs["variance"].publish(numpy_to_image(depth * 0.01, "32FC1", hdr))
        pubs["joint_states"].publish(JointState(header=hdr, name=names, position=[0.0] * len(names)))

    node.create_timer(1.0 / rate_hz, publish)


def run(args: argparse.Namespace) -> dict:
    """Start the view and the publishers, run the cap check and the load; the figures."""
    os.environ["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    width, height = (int(v) for v in args.size.lower().split("x"))
    port = free_port()
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="live_view_load_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    log = log_dir / "foxglove_view.log"
    cmd = [sys.executable, "-m", "probemde_nodes.nodes.foxglove_view", "--ros-args", "-p", f"port:={port}",
           "-p", f"host:={LOOPBACK}", "-p", f"max_clients:={args.max_clients}"]
    view = subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    rclpy.init()
    node = rclpy.create_node("live_view_load")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stopped = threading.Event()

    def spin() -> None:
        while not stopped.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    try:
        session_publisher(node, width, height, args.rate)
        spinner.start()
        wait_for_url(log, view)
        deadline = time.monotonic() + 60           # the view forwards the stream before the clients come
        while time.monotonic() < deadline and not node.get_subscriptions_info_by_topic("/probemde/depth"):
            time.sleep(0.1)
        time.sleep(args.warmup)
        start = rss_mib(view.pid)
        sampler = PeakRSS(view.pid)
        t0 = time.monotonic()
        figures = asyncio.run(check_cap(port, args.max_clients))
        figures |= asyncio.run(load(port, args.cycles, args.concurrent, args.hold))
        load_s = time.monotonic() - t0
        time.sleep(args.settle)
        after = rss_mib(view.pid)
        peak = sampler.stop()
    finally:
        stopped.set()
        if view.poll() is None:
            view.send_signal(2)
        try:
            view.wait(timeout=30)
        except subprocess.TimeoutExpired:
            view.kill()
            view.wait()
        if spinner.is_alive():
            spinner.join(timeout=5)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    lines = log.read_text(errors="replace").splitlines()
    errors = [ln for ln in lines if ERROR_LINE.search(ln)]
    return {**figures, "cycles": args.cycles, "concurrent": args.concurrent, "hold_s": args.hold,
            "rate_hz": args.rate, "size": f"{width}x{height}", "max_clients": args.max_clients,
            "load_s": round(load_s, 1), "rss_start_mib": round(start, 1), "rss_peak_mib": round(peak, 1),
            "rss_after_mib": round(after, 1), "rss_after_minus_start_mib": round(after - start, 1),
            "error_lines": len(errors), "first_errors": errors[:5],
            "refusal_log_lines": sum("refused live-view client" in ln for ln in lines),
            "view_exit_code": view.returncode, "log": str(log)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=300, help="connect/subscribe/leave cycles (default: 300)")
    p.add_argument("--concurrent", type=int, default=10, help="clients at a time (default: 10)")
    p.add_argument("--hold", type=float, default=1.0, help="seconds each client stays, reading nothing (default: 1)")
    p.add_argument("--rate", type=float, default=10.0, help="publishing rate of the streams [Hz] (default: 10)")
    p.add_argument("--size", default="640x480", help="image WxH of camera, depth and variance (default: 640x480)")
    p.add_argument("--max-clients", type=int, default=8, help="the view's max_clients (default: 8, its default)")
    p.add_argument("--warmup", type=float, default=3.0, help="seconds of streaming before the start RSS (default: 3)")
    p.add_argument("--settle", type=float, default=5.0, help="seconds after the last client before the final RSS "
                   "(default: 5)")
    p.add_argument("--log-dir", default=None, help="where the view's log goes (default: a temporary directory)")
    p.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    args = p.parse_args(argv)
    figures = run(args)
    command = "python -m bench.live_view_load " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"command: {command.strip()}")
    for key, value in figures.items():
        print(f"{key}: {value}")
    if args.json:
        args.json.write_text(json.dumps({"command": command.strip(), **figures}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
