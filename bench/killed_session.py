"""How often a session killed with SIGKILL leaves a finalised bag: each round starts `probemde session`, waits for
its first metric row, kills it, waits for its nodes (they stop on the parent-death signal) and opens the bag with
the mcap library's summary: a bag without its footer is a recorder whose shutdown was cut short (the figures are in
docs/BENCHMARKS.md).

With ``--recorder`` each round SIGKILLs the session's recorder alone (it cannot finalise its bag) right after the
metric row of ``--after`` probes, runs `probemde bag repair` and `probemde eval` on the repaired copy, and says
which of the rows the session printed the bag still gives.

    python -m bench.killed_session --rounds 20
    python -m bench.killed_session --recorder --after 10 --rounds 3
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader


def node_pids(parent: int, pattern: str = r"probemde_nodes\.(nodes|container)") -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(parent), "-f", pattern], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def _env() -> dict[str, str]:
    return {**os.environ, "PROBEMDE_NO_PROGRESS": "1", "ROS_DOMAIN_ID": str(100 + os.getpid() % 100),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def _probes(line: str) -> int | None:
    """The probe count of a metric row of the session's table, None for any other line."""
    cell = line.split("|")[1].strip() if line.startswith("|") else ""
    return int(cell) if cell.isdigit() else None


def recorder_round(out: Path, seed: str, after: int) -> tuple[list[int], list[int], str]:
    """(probe counts of the rows the session printed, of the rows `probemde eval` gives from the repaired bag,
    what went wrong) when the recorder alone is SIGKILLed right after the row of ``after`` probes."""
    cli = [sys.executable, "-m", "probemde_nodes.cli"]
    proc = subprocess.Popen([*cli, "session", "--seed", seed, "--out", str(out), "--timeout", "400"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=_env())
    printed = []
    for line in proc.stdout:
        if _probes(line) is not None:
            printed.append(_probes(line))
            if printed[-1] >= after:
                break
    for pid in node_pids(proc.pid, r"probemde_nodes\.nodes\.session_recorder"):
        os.kill(pid, signal.SIGKILL)
    proc.communicate(timeout=120)             # the session stops: one of its nodes died
    fixed = out / "bag_repaired"
    steps = [subprocess.run([*cli, "bag", "repair", str(out / "bag"), "--out", str(fixed)], capture_output=True,
                            text=True, env=_env())]
    if steps[0].returncode == 0:
        steps.append(subprocess.run([*cli, "eval", str(fixed)], capture_output=True, text=True, env=_env()))
    failed = [s for s in steps if s.returncode != 0]
    rows = [p for p in map(_probes, steps[-1].stdout.splitlines()) if p is not None] if not failed else []
    return printed, rows, failed[0].stderr.strip()[-200:] if failed else ""


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def one_round(out: Path, seed: str) -> tuple[bool, float, str]:
    """(bag finalised, seconds from the kill until the last node was gone, what went wrong: the reader's error,
    node logs with a traceback)."""
    proc = subprocess.Popen([sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", seed, "--out",
                             str(out), "--timeout", "400"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env=_env())
    for line in proc.stdout:
        if _probes(line) is not None:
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
    ap.add_argument("--recorder", action="store_true",
                    help="SIGKILL the recorder alone, then repair and evaluate its bag")
    ap.add_argument("--after", type=int, default=10, help="with --recorder: kill after this row (default %(default)s)")
    args = ap.parse_args(argv)
    if args.recorder:
        return recorder_main(args)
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


def recorder_main(args: argparse.Namespace) -> int:
    """--recorder: per round, the rows the session printed and those eval gives from the repaired bag."""
    good = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            printed, rows, problem = recorder_round((args.out or Path(tmp)) / f"round{i}", args.seed, args.after)
            good += len(rows) > 1
            print(f"round {i}: recorder killed after the rows {printed}; eval of the repaired bag: rows {rows}"
                  f"{'; ' + problem if problem else ''}", flush=True)
    print(f"{good} of {args.rounds} repaired bags give more than the 0-probe row; reproduce: python -m "
          f"bench.killed_session --recorder --after {args.after} --rounds {args.rounds} --seed {args.seed}")
    return 0 if good == args.rounds else 1


if __name__ == "__main__":
    raise SystemExit(main())
