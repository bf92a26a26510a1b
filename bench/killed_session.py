"""How often a session killed with SIGKILL leaves a finalised bag: each round starts `probemde session`, waits for
its first metric row, kills it, waits for its nodes (they stop on the parent-death signal) and opens the bag with
the mcap library's summary. Before commit f9956aa about one round in six left a bag without its footer (a second
KeyboardInterrupt cut the recorder's shutdown short); the figures are in docs/BENCHMARKS.md.

    python -m bench.killed_session --rounds 20
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader


def node_pids(parent: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(parent), "-f", r"probemde_nodes\.(nodes|container)"],
                         capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def one_round(out: Path, seed: str) -> tuple[bool, float, str]:
    """(bag finalised, seconds from the kill until the last node was gone, what went wrong: the reader's error,
    node logs with a traceback)."""
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1", "ROS_DOMAIN_ID": str(100 + os.getpid() % 100),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.Popen([sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", seed, "--out",
                             str(out), "--timeout", "400"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env=env)
    for line in proc.stdout:
        if line.startswith("|") and line.split("|")[1].strip().isdigit():
            break
    nodes = node_pids(proc.pid)
    t0 = time.monotonic()
    proc.kill()
    proc.wait()
    while any(running(p) for p in nodes) and time.monotonic() - t0 < 60:
        time.sleep(0.02)
    gone_s = time.monotonic() - t0
    logs = [f.name for f in (out / "logs").glob("*.log") if "Traceback" in f.read_text(errors="replace")]
    try:
        with open(next((out / "bag").glob("*.mcap")), "rb") as fh:
            ok = make_reader(fh).get_summary() is not None
        problem = "" if ok else "no summary"
    except Exception as exc:  # what a reader meets in a bag cut short
        ok, problem = False, f"{type(exc).__name__}: {exc}"[:120]
    return ok, gone_s, "; ".join([problem] * bool(problem) + [f"a traceback in {n}" for n in logs])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=10, help="sessions to kill (default %(default)s)")
    ap.add_argument("--seed", default="200001", help="the session's scene (default %(default)s, the tests')")
    ap.add_argument("--out", type=Path, default=None, help="keep each round's session here (default: deleted)")
    args = ap.parse_args(argv)
    finalised = clean = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            ok, gone_s, problem = one_round((args.out or Path(tmp)) / f"round{i}", args.seed)
            finalised += ok
            clean += not problem
            print(f"round {i}: {'finalised' if ok else 'NOT finalised'}, nodes gone {gone_s:.2f} s after the kill"
                  f"{'; ' + problem if problem else ''}", flush=True)
    print(f"{finalised} of {args.rounds} bags finalised, {clean} rounds without a problem; reproduce: "
          f"python -m bench.killed_session --rounds {args.rounds} --seed {args.seed}")
    return 0 if clean == args.rounds else 1


if __name__ == "__main__":
    raise SystemExit(main())
