"""Session start-up: from `probemde session` starting its nodes to the first prediction the loop acts on.

Runs ``probemde session --iterations 0`` (the graph comes up, the camera streams, the server predicts once and the
planner reports it) --runs times on the shipped defaults and prints, per run and as medians, the start-up
(``timing.startup_s``: launch of the first node to the first snapshot at the monitor) and when each node was
discovered ready (``timing.node_ready_s``). With ``--modes composed,isolated`` the two process layouts alternate
run by run (the default composes the torch nodes in one process; ``--isolate`` gives each node its own), and the
ratio of their medians is printed. Run from another checkout with PYTHONPATH pointing at its src/ to measure older
code with the same environment (older code knows only the isolated layout: use ``--modes default``).

    python -m bench.startup [--runs 3] [--modes composed,isolated]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: mode -> extra arguments of `probemde session`
MODES = {"default": [], "composed": [], "isolated": ["--isolate"]}


def _run_once(out: Path, mode: str) -> dict | None:
    done = subprocess.run([sys.executable, "-m", "probemde_nodes.cli", "session", "--iterations", "0",
                           "--out", str(out), *MODES[mode]], capture_output=True, text=True)
    if done.returncode != 0:
        print(f"{mode}: session failed ({done.returncode}): {done.stderr.strip()[-500:]}", file=sys.stderr)
        return None
    return json.loads((out / "session.json").read_text())["config"]["timing"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3, help="sessions to start per mode (default: 3)")
    p.add_argument("--modes", default="default",
                   help="comma-separated process layouts, alternated run by run: default, composed, isolated "
                        "(default: default, the shipped layout)")
    args = p.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        p.error(f"unknown mode(s) {', '.join(bad) or '(none)'}; expected {', '.join(MODES)}")
    startup: dict[str, list[float]] = {m: [] for m in modes}
    ready: dict[str, dict[str, list[float]]] = {m: {} for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            for mode in modes:
                timing = _run_once(Path(tmp) / f"{mode}{k}", mode)
                if timing is None:
                    return 1
                startup[mode].append(timing["startup_s"])
                for name, s in timing.get("node_ready_s", {}).items():
                    ready[mode].setdefault(name, []).append(s)
                nodes = ", ".join(f"{n} {s:.1f}" for n, s in sorted(timing.get("node_ready_s", {}).items(),
                                                                      key=lambda kv: kv[1]))
                print(f"run {k} ({mode}): start-up {timing['startup_s']:.2f} s; nodes ready [s]: "
                      f"{nodes or 'not recorded'}")
    for mode in modes:
        values = startup[mode]
        print(f"{mode}: median start-up over {args.runs} runs {np.median(values):.2f} s (min {min(values):.2f}, "
              f"max {max(values):.2f})")
        for name, v in sorted(ready[mode].items(), key=lambda kv: np.median(kv[1])):
            print(f"  {name}: ready after {np.median(v):.2f} s (median)")
    if len(modes) > 1:
        base = np.median(startup[modes[-1]])
        for mode in modes[:-1]:
            print(f"ratio {mode} / {modes[-1]}: {np.median(startup[mode]) / base:.2f}")
    print(f"reproduce: python -m bench.startup --runs {args.runs}" + (f" --modes {args.modes}"
                                                                       if args.modes != "default" else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
