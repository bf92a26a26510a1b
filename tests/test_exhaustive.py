"""The paper's physical-experiment protocol: `probemde session --exhaustive N` probes a grid and records it;
`probemde eval BAG --protocol exhaustive` replays the strategies offline on the recorded probes only."""
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message

from probemde_core.arm import reachability_mask
from probemde_core.bag import BagWriter, decode_cdr, read_bag
from probemde_core.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.exhaustive import (ProbeSet, exhaustive_grid, held_out_metrics, load_probe_set, probed_region,
                                      run_exhaustive, snap_to_probes, voronoi_depth)
from probemde_core.messages import cloud_to_numpy
from probemde_core.metrics import METRIC_KEYS, depth_metrics
from probemde_core.planners import PLANNER_NAMES
from probemde_core.scene import AirwayScene
from probemde_nodes import conversions as cv
from probemde_nodes.cli import main as cli_main

from rosgraph import isolate_domain, tiny_ensemble

SEED = 200001
T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", resolution=(32, 32))


@pytest.fixture(scope="module")
def frame():
    return AirwayScene.from_seed(SEED).render(64, 64)


def hand_probes(frame, n=60) -> ProbeSet:
    """A probe set as an exhaustive session would record it, but with ground-truth depths on a valid-pixel grid."""
    valid = np.isfinite(frame.depth) & (frame.depth > 0)
    px = exhaustive_grid(valid, n)
    return ProbeSet(rgb=frame.rgb, camera=frame.camera, uv=px.astype(np.float64),
                    depth_m=frame.depth[px[:, 1], px[:, 0]].astype(np.float64), source="hand-built")


# ----------------------------------------------------------------------------- units

def test_grid_is_regular_inside_the_reachable_pixels(frame):
    reach = reachability_mask(frame.camera, frame.depth)
    grid = exhaustive_grid(reach, 300)
    assert abs(len(grid) - 300) <= 30, len(grid)
    assert reach[grid[:, 1], grid[:, 0]].all()
    assert len(np.unique(grid, axis=0)) == len(grid)
    # a regular grid: rows and columns are shared by many points, spacing about sqrt(area / n)
    assert len(np.unique(grid[:, 0])) < len(grid) / 4 and len(np.unique(grid[:, 1])) < len(grid) / 4
    step = np.diff(np.unique(grid[:, 0]))
    assert step.min() >= 1 and step.max() - step.min() <= 1
    small = np.zeros((10, 10), bool)
    small[2:4, 3:6] = True
    assert sorted(map(tuple, exhaustive_grid(small, 50))) == sorted((u, v) for v in (2, 3) for u in (3, 4, 5))
    with pytest.raises(ProbeMDEError, match="positive"):
        exhaustive_grid(small, 0)


def test_snap_takes_the_nearest_probe_not_used_yet():
    probes = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0], [5.0, 5.0]])
    used = np.array([False, False, False, False, True])
    got = snap_to_probes(np.array([[5, 5], [9, 1], [8, 2]]), probes, used)
    # (5, 5) is used: nearest unused are all at the same distance -> lowest index 0;
    # (9, 1) takes 1; (8, 2) would take 1 too but it is taken by then -> 3 (|(2, 8)| < |(8, 8)|)
    assert got.tolist() == [0, 1, 3]
    assert used.tolist() == [False, False, False, False, True], "the caller's mask is not changed"
    with pytest.raises(ProbeMDEError, match="only 4 recorded probes"):
        snap_to_probes(np.zeros((5, 2)), probes, used)


def test_held_out_metrics_score_only_the_held_out_probes():
    pred = np.full((4, 6), 0.02)
    pred[1, 2] = 0.03
    uv = np.array([[2.2, 0.9], [0.0, 0.0], [5.0, 3.0], [4.4, 2.6]])     # pixels (2, 1), (0, 0), (5, 3), (4, 3)
    depth = np.array([0.025, 0.02, 0.01, 0.04])
    held = np.array([True, False, True, True])
    m = held_out_metrics(pred, uv, depth, held)
    p, d = np.array([0.03, 0.02, 0.02]), np.array([0.025, 0.01, 0.04])
    assert m["abs_rel"] == pytest.approx(np.mean(np.abs(d - p) / d))
    assert m["rmse"] == pytest.approx(np.sqrt(np.mean((d - p) ** 2)))
    changed = depth.copy()
    changed[1] = 5.0                                        # a probe given to the model does not count
    assert held_out_metrics(pred, uv, changed, held) == m
    changed[0] = 0.5
    assert held_out_metrics(pred, uv, changed, held)["abs_rel"] != m["abs_rel"]


def test_voronoi_ground_truth_and_probed_region():
    uv = np.array([[1.0, 1.0], [8.0, 1.0], [1.0, 6.0]])
    depth = np.array([0.01, 0.02, 0.03])
    vor = voronoi_depth(uv, depth, (8, 10))
    assert vor.shape == (8, 10) and vor.dtype == np.float32
    assert vor[1, 1] == np.float32(0.01) and vor[0, 9] == np.float32(0.02) and vor[7, 0] == np.float32(0.03)
    assert vor[1, 4] == np.float32(0.01) and vor[1, 5] == np.float32(0.02)    # the boundary between 1 and 8
    region = probed_region(uv, (8, 10), radius_px=1.0)
    assert region.sum() == 3 * 5 and region[1, 1] and not region[4, 4]


def test_replay_gives_the_model_only_snapped_probes_and_evaluates_on_the_rest(weights, frame):
    ens = Ensemble.load(weights)
    ps = hand_probes(frame)
    res = run_exhaustive(ens, ps, PLANNER_NAMES, iterations=2, per_iteration=5, seed=3,
                         keep_predictions=PLANNER_NAMES)
    n = len(ps)
    w, h = ens.resolution
    grid = ps.uv_on_grid(w, h)
    for name, run in res.runs.items():
        given = run.given
        assert run.probes == [0, 5, 10] and run.held_out == [n, n - 5, n - 10]
        assert len(set(given.tolist())) == 10, f"{name} used a probe twice"
        used = np.zeros(n, bool)
        for it, (queries, chosen) in enumerate(zip(run.queries, run.chosen), start=1):
            for q, c in zip(queries, chosen):             # each query got the nearest probe still unused
                d = np.hypot(*(grid - q).T)
                assert d[c] <= d[~used].min() + 1e-9
                used[c] = True
            pred = run.predictions[it]
            again = ens.predict(ps.rgb, ps.sparse_points(given[:5 * it]))      # what the model was given
            np.testing.assert_allclose(pred.depth, again.depth, rtol=1e-5)
            held = ~used
            assert run.metrics[it] == held_out_metrics(pred.depth, grid, ps.depth_m, held)
            rows = np.clip(np.rint(grid[held, 1]).astype(int), 0, h - 1)
            cols = np.clip(np.rint(grid[held, 0]).astype(int), 0, w - 1)
            assert run.metrics[it] == depth_metrics(pred.depth[rows, cols], ps.depth_m[held])
    doc = res.to_json()
    assert set(doc["results"]) == set(PLANNER_NAMES)
    again = run_exhaustive(ens, ps, PLANNER_NAMES, iterations=2, per_iteration=5, seed=3).to_json()
    assert again["results"] == doc["results"] and again["runs"]["random"]["probe_indices"] == \
        doc["runs"]["random"]["probe_indices"]
    other = run_exhaustive(ens, ps, ["random"], iterations=2, per_iteration=5, seed=4).to_json()
    assert other["runs"]["random"]["probe_indices"] != doc["runs"]["random"]["probe_indices"]
    with pytest.raises(ProbeMDEError, match="leaves none to evaluate"):
        run_exhaustive(ens, ps, ["random"], iterations=len(ps), per_iteration=1)
    with pytest.raises(ProbeMDEError, match="Table II has no such row"):
        run_exhaustive(ens, ps, ["no_sparse"])


# ----------------------------------------------------------------------------- bad input

def write_bag(path: Path, frame, probes: ProbeSet | None, session_res=None, skip=(), custom_measurements=False):
    """A bag with the camera, its info and one measurements cloud (as a lab's own stack could record)."""
    hdr = cv.header(Time(sec=1_700_000_000))
    with BagWriter(path) as w:
        if "image" not in skip:
            w.add_message("/camera/image_raw", "sensor_msgs/msg/Image",
                          serialize_message(cv.numpy_to_image(frame.rgb, "rgb8", hdr)), T0)
        if "info" not in skip:
            w.add_message("/camera/camera_info", "sensor_msgs/msg/CameraInfo",
                          serialize_message(cv.camera_info(frame.camera, hdr)), T0)
        if session_res is not None:
            w.add_message("/probemde/camera_info", "sensor_msgs/msg/CameraInfo",
                          serialize_message(cv.camera_info(frame.camera.scaled(*session_res), hdr)), T0 + 1)
        if custom_measurements:
            w.add_topic("/probemde/measurements", "lab_msgs/msg/Contacts", definition="float64 x\n")
            w.add_message("/probemde/measurements", "lab_msgs/msg/Contacts",
                          b"\x00\x01\x00\x00" + struct.pack("<d", 1.0), T0 + 2)
        elif "measurements" not in skip:
            uv = probes.uv if probes is not None else np.zeros((0, 2))
            z = probes.depth_m if probes is not None else np.zeros(0)
            p = frame.camera.back_project(uv, z)
            cloud = cv.numpy_to_cloud({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "u": uv[:, 0], "v": uv[:, 1]}, hdr)
            w.add_message("/probemde/measurements", "sensor_msgs/msg/PointCloud2", serialize_message(cloud), T0 + 2)
    return path


def test_a_lab_recorded_bag_is_read_back_exactly(tmp_path, frame):
    ps = hand_probes(frame, 30)
    got = load_probe_set(write_bag(tmp_path / "lab.mcap", frame, ps, session_res=(32, 32)))
    np.testing.assert_allclose(got.uv, ps.uv, atol=1e-4)
    np.testing.assert_allclose(got.depth_m, ps.depth_m, rtol=1e-6)
    assert got.camera == frame.camera and np.array_equal(got.rgb, frame.rgb) and got.session_resolution == (32, 32)


@pytest.mark.parametrize("case, message", [
    ("not_mcap", "not an MCAP file"),
    ("no_measurements", "lacks /probemde/measurements"),
    ("no_camera_info", "lacks /camera/camera_info"),
    ("custom_type", "message type lab_msgs/msg/Contacts, expected sensor_msgs/msg/PointCloud2"),
    ("no_contacts", "no recorded contact"),
    ("other_profile", "recorded with an ensemble at 48x48, but the given ensemble works at 32x32"),
    ("bad_strategy", "unknown strategy 'nearest'"),
])
def test_bad_input_is_one_clear_line_and_nothing_is_written(tmp_path, frame, weights, capsys, case, message):
    ps = hand_probes(frame, 40)
    bag = tmp_path / "in.mcap"
    if case == "not_mcap":
        bag.write_text("a text file\n")
    else:
        write_bag(bag, frame, None if case == "no_contacts" else ps,
                  session_res=(48, 48) if case == "other_profile" else None,
                  skip={"no_measurements": ("measurements",), "no_camera_info": ("info",)}.get(case, ()),
                  custom_measurements=case == "custom_type")
    out = tmp_path / "out"
    rc = cli_main(["eval", str(bag), "--protocol", "exhaustive", "--weights", str(weights), "--iterations", "1",
                   "--strategies", "nearest" if case == "bad_strategy" else "random,probemde",
                   "--json", str(out / "r.json"), "--markdown", str(out / "t.md"), "--figure", str(out / "f.png")])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not out.exists(), "nothing written"


def test_exhaustive_only_options_are_refused_for_the_session_protocol(tmp_path, frame, capsys):
    bag = write_bag(tmp_path / "in.mcap", frame, hand_probes(frame, 20))
    assert cli_main(["eval", str(bag), "--markdown", str(tmp_path / "t.md")]) == 2
    assert "--markdown only apply to --protocol exhaustive" in capsys.readouterr().err


def test_an_unwritable_output_fails_before_the_replay(tmp_path, frame, weights, capsys):
    bag = write_bag(tmp_path / "in.mcap", frame, hand_probes(frame, 20))
    (tmp_path / "file").write_text("x")
    rc = cli_main(["eval", str(bag), "--protocol", "exhaustive", "--weights", str(weights),
                   "--json", str(tmp_path / "ok.json"), "--figure", str(tmp_path / "file" / "fig.png")])
    assert rc == 2 and "is not a directory" in capsys.readouterr().err
    assert not (tmp_path / "ok.json").exists()


# ----------------------------------------------------------------------------- end to end over DDS

@pytest.fixture(scope="module")
def exhaustive_session(tmp_path_factory, weights):
    isolate_domain()
    out = tmp_path_factory.mktemp("exhaustive")
    env = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}
    cmd = [sys.executable, "-m", "probemde_nodes.cli", "session", "--seed", str(SEED), "--out", str(out),
           "--weights", str(weights), "--exhaustive", "64", "--exhaustive-batch", "32", "--timeout", "300"]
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
    assert list(doc["results"]) == list(PLANNER_NAMES)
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
    assert (out / "fig5.png").stat().st_size > 10_000
    assert cli_main(args + ["--json", str(out / "again.json")]) == 0
    again = json.loads((out / "again.json").read_text())
    assert again["results"] == doc["results"]                        # same seed, same numbers and choices
    for key in ("queries_uv", "probe_indices", "snap_distance_px"):
        assert [r[key] for r in again["runs"].values()] == [r[key] for r in doc["runs"].values()]
