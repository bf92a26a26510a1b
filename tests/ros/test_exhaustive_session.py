"""The paper's physical-experiment protocol with ROS: a bag a lab's stack records (real rclpy messages) is read
back exactly; `probemde session --exhaustive N` probes a grid over DDS and records it, and
`probemde eval BAG --protocol exhaustive` replays the strategies offline on the recorded probes only.

The protocol's core is tested in tests/core/test_exhaustive.py, the eval CLI's input errors in
tests/cli/test_cli_exhaustive.py."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from probemde_core.arm.arm_config import load_arm_configs
from probemde_core.arm.urdf import ROOT_LINK, joint_names
from probemde_core.wire.bag import decode_cdr, read_bag
from probemde_core.evaluation.exhaustive import load_probe_set
from probemde_core.wire.messages import cloud_to_numpy
from probemde_core.metrics import METRIC_KEYS
from probemde_core.planning import planner_names
from probemde_nodes.cli import main as cli_main

from helpers import EXHAUSTIVE_SEED as SEED
from helpers import assert_figure, exhaustive_frame, hand_probes, tiny_ensemble
from rclpy_bags import write_bag
from rosgraph import isolate_domain


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A tiny ensemble at the recording ensemble's size, for the offline replay."""
    return tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", resolution=(64, 64))


@pytest.fixture(scope="module")
def frame():
    return exhaustive_frame()


# ----------------------------------------------------------------------------- a recorded bag

def test_a_lab_recorded_bag_is_read_back_exactly(tmp_path, frame):
    ps = hand_probes(frame, 30)
    got = load_probe_set(write_bag(tmp_path / "lab.mcap", frame, ps, session_res=(32, 32)))
    np.testing.assert_allclose(got.uv, ps.uv, atol=1e-4)
    np.testing.assert_allclose(got.depth_m, ps.depth_m, rtol=1e-6)
    assert got.camera == frame.camera and np.array_equal(got.rgb, frame.rgb) and got.session_resolution == (32, 32)


# ----------------------------------------------------------------------------- end to end over DDS

@pytest.fixture(scope="module")
def exhaustive_session(tmp_path_factory):
    """The session runs a trained ensemble (the shipped 64x64 one): the arm driver refuses a map that disagrees with
    its own touches (docs/SAFETY.md), as a random tiny ensemble's map after the first batch does."""
    isolate_domain()
    out = tmp_path_factory.mktemp("exhaustive")
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    cmd = [sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", str(SEED), "--out", str(out),
           "--weights", "cpu", "--exhaustive", "64", "--exhaustive-batch", "32", "--camera-size", "64x64",
           "--timeout", "300"]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc.stdout


@pytest.mark.slow
def test_exhaustive_session_records_a_grid_of_probes(exhaustive_session):
    out, stdout = exhaustive_session
    doc = json.loads((out / "session.json").read_text())
    ex = doc["config"]["exhaustive"]
    assert doc["config"]["stopped_by"] == "exhaustive"
    assert ex["requested"] == 64 and 55 <= ex["targets"] <= 70 and ex["probed"] == ex["targets"]
    assert 0 < ex["contacts"] <= ex["targets"] and ex["statuses"].get("contact") == ex["contacts"]
    assert f"{ex['contacts']} made contact" in stdout
    entries = doc["results"]["exhaustive"]
    # (the 0-probe row is missing when the monitor joined after the camera's first frame: a startup race of
    # the graph, see session.run_session; the batches themselves always show)
    assert [e["probes"] for e in entries][-2:] == [32, ex["targets"]]
    targets = [m for m in read_bag(out / "bag", "/probemde/probe_targets")]
    assert len(targets) == 2, "batches of 32, then done"
    # every joint state names every joint of both arms (robot_state_publisher places all links from each one); a
    # grid over the image: both arms probe
    states = [decode_cdr(m.type_name, m.data) for m in read_bag(out / "bag", "/arm/joint_states")]
    frames = {(js.header.frame_id, tuple(js.name)) for js in states}
    arms = load_arm_configs()
    assert frames == {(ROOT_LINK, tuple(n for a in arms for n in joint_names(a)))}, frames
    sizes = [len(joint_names(a)) for a in arms]
    moved = [np.ptp(np.array([js.position for js in states]), 0)[sum(sizes[:k]):sum(sizes[:k + 1])].max()
             for k in range(len(arms))]
    assert min(moved) > 0, moved


@pytest.mark.slow
def test_eval_exhaustive_on_the_session_bag(exhaustive_session, weights, capsys):
    out, _ = exhaustive_session
    bag = out / "bag"
    contacts = json.loads((out / "session.json").read_text())["config"]["exhaustive"]["contacts"]
    args = ["eval", str(bag), "--protocol", "exhaustive", "--weights", str(weights), "--iterations", "2",
            "--per-iteration", "5", "--seed", "7"]
    assert cli_main(args + ["--json", str(out / "ex.json"), "--markdown", str(out / "table2.md"),
                            "--figure", str(out / "fig5.png")]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "ex.json").read_text())
    # the recorded probes are the contacts of the bag's last measurements message, read independently here
    (last,) = list(read_bag(bag, "/probemde/measurements"))[-1:]
    cols = cloud_to_numpy(decode_cdr(last.type_name, last.data), ("u", "v", "z"))
    recorded = np.stack([cols["u"], cols["v"]], 1)
    assert len(recorded) == contacts == doc["config"]["recorded_probes"]
    np.testing.assert_allclose(doc["recorded_probes"]["uv"], recorded, rtol=1e-6)
    np.testing.assert_allclose(doc["recorded_probes"]["depth_m"], cols["z"], rtol=1e-6)
    n = len(recorded)
    assert list(doc["results"]) == list(planner_names())
    for name, entries in doc["results"].items():
        assert [e["probes"] for e in entries] == [0, 5, 10]
        assert [e["held_out"] for e in entries] == [n, n - 5, n - 10]
        for e in entries:
            assert set(e["mean"]) == set(METRIC_KEYS) and all(np.isfinite(v) for v in e["mean"].values())
            assert all(v is None for v in e["ci95"].values())
        idx = [i for it in doc["runs"][name]["probe_indices"] for i in it]
        assert len(idx) == len(set(idx)) == 10 and all(0 <= i < n for i in idx)   # recorded probes, each once
    table = (out / "table2.md").read_text()
    assert "| Method | AbsRel | SqRel (mm) | RMSE (mm)" in table and "ProbeMDE (Ours) (10 probes)" in table
    assert table.strip() in printed
    assert_figure(out / "fig5.png", (1365, 858), (2, 3), min_ink=0.4, min_colour=0.15)           # six image panels
    assert cli_main(args + ["--json", str(out / "again.json")]) == 0
    again = json.loads((out / "again.json").read_text())
    assert again["results"] == doc["results"]                        # same seed, same numbers and choices
    for key in ("queries_uv", "probe_indices", "snap_distance_px"):
        assert [r[key] for r in again["runs"].values()] == [r[key] for r in doc["runs"].values()]
