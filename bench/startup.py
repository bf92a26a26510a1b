"""Session start-up: from `probemde session` starting its nodes to the first prediction the loop acts on.

Runs ``probemde session --iterations 0`` (the graph comes up, the camera streams, the server predicts once and the
planner reports it) --runs times on the shipped defaults and prints, per run and as medians, the start-up
(``timing.startup_s``: launch of the first node to the first snapshot at the monitor) and when each node was
discovered ready (``timing.node_ready_s``). Run from another checkout with PYTHONPATH pointing at its src/ to
measure older code with the same environment.

    python -m bench.startup [--runs 3]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3, help="sessions to start (default: 3)")
    args = p.parse_args(argv)
    startup, ready = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            out = Path(tmp) / f"run{k}"
            done = subprocess.run([sys.executable, "-m", "probemde_nodes.cli", "session", "--iterations", "0",
                                   "--out", str(out)], capture_output=True, text=True)
            if done.returncode != 0:
                print(f"run {k}: session failed ({done.returncode}): {done.stderr.strip()[-500:]}", file=sys.stderr)
                return 1
            timing = json.loads((out / "session.json").read_text())["config"]["timing"]
            startup.append(timing["startup_s"])
            for name, s in timing.get("node_ready_s", {}).items():
                ready.setdefault(name, []).append(s)
            nodes = ", ".join(f"{n} {s:.1f}" for n, s in sorted(timing.get("node_ready_s", {}).items(),
                                                                  key=lambda kv: kv[1]))
            print(f"run {k}: start-up {timing['startup_s']:.2f} s; nodes ready [s]: {nodes or 'not recorded'}")
    print(f"median start-up over {args.runs} runs: {np.median(startup):.2f} s (min {min(startup):.2f}, "
          f"max {max(startup):.2f})")
    for name, values in sorted(ready.items(), key=lambda kv: np.median(kv[1])):
        print(f"  {name}: ready after {np.median(values):.2f} s (median)")
    print(f"reproduce: python -m bench.startup --runs {args.runs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
