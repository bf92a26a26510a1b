"""The paper's physical-experiment protocol, its core: the probe grid, snapping to recorded probes, held-out
metrics and the offline replay of the strategies on a probe set.

`probemde eval BAG --protocol exhaustive` (the CLI) is tested in tests/cli/test_cli_exhaustive.py; a recorded
bag read back and `probemde session --exhaustive N` over DDS in tests/ros/test_exhaustive_session.py."""
import numpy as np
import pytest

from probemde_core.arm import reachability_mask
from probemde_core.model.ensemble import Ensemble
from probemde_core.errors import ProbeMDEError
from probemde_core.evaluation.exhaustive import held_out_metrics, probed_region, run_exhaustive, snap_to_probes, voronoi_depth
from probemde_core.planning.grid import exhaustive_grid
from probemde_core.metrics import depth_metrics
from probemde_core.planning import planner_names

from helpers import exhaustive_frame, hand_probes, tiny_ensemble


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", resolution=(32, 32))


@pytest.fixture(scope="module")
def frame():
    return exhaustive_frame()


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
    res = run_exhaustive(ens, ps, planner_names(), iterations=2, per_iteration=5, seed=3,
                         keep_predictions=planner_names())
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
    assert set(doc["results"]) == set(planner_names())
    again = run_exhaustive(ens, ps, planner_names(), iterations=2, per_iteration=5, seed=3).to_json()
    assert again["results"] == doc["results"] and again["runs"]["random"]["probe_indices"] == \
        doc["runs"]["random"]["probe_indices"]
    other = run_exhaustive(ens, ps, ["random"], iterations=2, per_iteration=5, seed=4).to_json()
    assert other["runs"]["random"]["probe_indices"] != doc["runs"]["random"]["probe_indices"]
    with pytest.raises(ProbeMDEError, match="leaves none to evaluate"):
        run_exhaustive(ens, ps, ["random"], iterations=len(ps), per_iteration=1)
    with pytest.raises(ProbeMDEError, match="Table II has no such row"):
        run_exhaustive(ens, ps, ["no_sparse"])
