"""`probemde session --strategy lookahead` over real DDS: the planner node loads the session's ensemble (the one
the MDE server gets), keeps the camera images by stamp and plans with hallucinated touches; the arm driver
retracts into the channel between probes (the 'channel' transit, not the default); with a learned surrogate beside
the ensemble the planner scores with it. The planner itself
is tested without ROS in tests/core/test_lookahead.py."""
import json
import os
import subprocess
import sys

import pytest

from bench.lookahead_gain import relative_gains, stack_states, state_gains
from probemde_core.model.ensemble import Ensemble
from probemde_core.planning.touch_gain import GAIN_FILE, TouchGainModel
from probemde_core.sensing.ground_truth import GroundTruthSensor
from probemde_core.wire.bag import read_bag

from helpers import tiny_ensemble
from rosgraph import isolate_domain

SEED = "200001"


@pytest.fixture(autouse=True)
def domain():
    isolate_domain()


@pytest.mark.slow
def test_session_with_the_lookahead_planner(tmp_path):
    weights = tiny_ensemble(tmp_path / "tiny", resolution=(32, 32))     # the camera streams 64 x 64
    # with a learned surrogate beside it (fitted to three of its states), which the planner node then scores with
    ensemble, world = Ensemble.load(weights), GroundTruthSensor()
    states = stack_states([state_gains(seed, ensemble, world) for seed in (50000, 50001, 50002)])
    TouchGainModel.fit(states["features"], relative_gains(states)).save(weights / GAIN_FILE)
    out = tmp_path / "session"
    cmd = [sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", SEED, "--out", str(out),
           "--weights", str(weights), "--strategy", "lookahead", "--iterations", "1", "--per-iteration", "3",
           "--arm-transit", "channel", "--camera-size", "64x64", "--timeout", "300"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PROBEMDE_NO_PROGRESS": "1"},
                          timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((out / "session.json").read_text())
    assert doc["config"]["strategy"] == "lookahead" and doc["config"]["stopped_by"] == "budget"
    assert doc["config"]["arm_transit"] == "channel"             # the arm driver's probe_transit parameter
    entries = doc["results"]["lookahead"]
    # (the 0-probe row is missing when the monitor joined after the camera's first frame; see test_exhaustive_session)
    assert entries[-1]["probes"] == 3
    targets = list(read_bag(out / "bag", "/probemde/probe_targets"))
    assert len(targets) == 1, "one iteration of three targets"
    log = (out / "logs" / "container.log").read_text()          # the planner, composed with the other torch nodes
    assert "Traceback" not in log and "done after 3 probes" in log, log[-2000:]
    assert "lookahead scores its candidates with the ensemble's learned surrogate" in log, log[-2000:]
