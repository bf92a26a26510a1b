"""The analysis tools of bench/ on hand-built runs: touches that make a run worse than none are flagged and two
runs are paired per scene; touch sets' shapes tell a dense cluster from spread touches. (The block runner, the run
comparison and the touch-noise calibration are `probemde` commands: tests/cli/test_cli_tools.py.)"""
import numpy as np
import pytest

from helpers import run_doc


def test_touch_monotone_flags_every_k_worse_than_no_touches_and_pairs_the_runs(capsys):
    from bench import touch_monotone
    new = run_doc([1, 2], [[0.10, 0.09, 0.11], [0.20, 0.15, 0.21]], [[0, 1, 2], [0, 1, 2]], per_iteration=5)
    old = run_doc([1, 2], [[0.10, 0.12, 0.14], [0.20, 0.22, 0.25]], [[0, 1, 2], [0, 1, 2]], per_iteration=5)
    rows = touch_monotone.table(new, old)
    abs_rel = {r["k"]: r for r in rows if r["metric"] == "abs_rel"}
    assert sorted(abs_rel) == [5, 10]
    assert abs_rel[5]["vs_none"]["diff"] == pytest.approx(-0.03)          # better than none
    assert abs_rel[10]["vs_none"]["diff"] == pytest.approx(0.01)          # worse: flagged
    assert abs_rel[10]["vs_before"]["diff"] == pytest.approx(-0.035)      # new - old, paired per scene
    text = touch_monotone.markdown(rows, "new")
    assert text.count("**worse**") == 2 and "| random | 10 |" in text    # AbsRel and RMSE at k = 10
    old["per_scene"]["random"]["seeds"] = [1, 3]
    with pytest.raises(touch_monotone.ProbeMDEError, match="same scenes"):
        touch_monotone.table(new, old)


def test_touch_cluster_shapes_tell_a_dense_cluster_from_spread_touches():
    from bench import touch_clusters
    cluster = np.array([[10, 10], [11, 10], [10, 12], [12, 11], [10, 10]], dtype=float)   # one pixel twice
    spread = np.array([[0, 0], [40, 0], [0, 40], [40, 40]], dtype=float)
    c, s = touch_clusters.set_shape(cluster), touch_clusters.set_shape(spread)
    assert (c["n"], c["distinct"], c["max_within5"], c["within5_share"]) == (5, 4, 4, 1.0)
    assert (s["distinct"], s["max_within5"], s["within5_share"]) == (4, 1, 0.0)
    assert c["gyration_px"] < 2 < 20 < s["gyration_px"]
    rings = touch_clusters.ring_means(np.arange(4.0).reshape(2, 2), np.array([[0.0, 6.0], [20.0, 100.0]]),
                                      np.ones((2, 2), bool))
    assert rings == [0.0, 1.0, 2.0, pytest.approx(float("nan"), nan_ok=True), 3.0]
