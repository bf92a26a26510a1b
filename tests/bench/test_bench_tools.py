"""The tools behind the pre-registered block and paired run comparisons (bench/): a block refuses another plan and
counts its chunks without reading them, joins only chunks run alike, and runs are paired at equal simulated time."""
import argparse
import json

import numpy as np
import pytest

from bench import block, compare_runs
from probemde_core.metrics import METRIC_KEYS

from helpers import assert_figure

PLAN = {"seeds": [100, 130], "chunk": 10, "benchmark_args": ["--probe", "arm"]}


def run_doc(scenes, curves, seconds, **config):
    """A benchmark JSON's parts these tools read: per scene, every metric per iteration (AbsRel as given, the
    others derived from it), attempts, contacts and probing seconds."""
    metrics = [[{**{k: a / 3 for k in METRIC_KEYS}, "abs_rel": a, "rmse": a / 40} for a in curve] for curve in curves]
    attempts = [[5 * i for i in range(len(curve))] for curve in curves]
    return {"config": {"touch": "arm", **config},
            "per_scene": {"random": {"seeds": list(scenes), "metrics": metrics, "probing_s": seconds,
                                     "attempts": attempts, "contacts": [[n - n // 5 for n in a] for a in attempts]}}}


def test_equal_time_reads_the_other_run_where_it_had_probed_as_long():
    b = run_doc([1, 2], [[0.10, 0.08, 0.06], [0.20, 0.10, 0.05]], [[0.0, 10.0, 30.0], [0.0, 20.0, 40.0]])
    np.testing.assert_allclose(compare_runs.values_at_seconds(b, "random", "abs_rel", np.array([20.0, 50.0])),
                               [0.07, 0.05])                       # between iterations; past its end, its last
    a = run_doc([1, 2], [[0.10, 0.07], [0.20, 0.05]], [[0.0, 20.0], [0.0, 40.0]])
    at = compare_runs.compare_at_equal_time(a, b, ["abs_rel"])["random"]["abs_rel"]
    assert at["a"] == pytest.approx(0.06) and at["b"] == pytest.approx(0.06) and at["diff"] == pytest.approx(0.0)
    ideal = {"config": {}, "per_scene": {"random": {"seeds": [1, 2], "metrics": a["per_scene"]["random"]["metrics"]}}}
    with pytest.raises(compare_runs.ProbeMDEError, match="probing seconds"):
        compare_runs.compare_at_equal_time(a, ideal, ["abs_rel"])


def test_a_block_refuses_another_plan_and_counts_chunks_unread(tmp_path, capsys):
    (tmp_path / "block.json").write_text(json.dumps({**PLAN, "commit": "0123456789"}))
    with pytest.raises(SystemExit, match="holds a block planned as"):
        block.check_plan(tmp_path, {**PLAN, "benchmark_args": ["--probe", "arm", "--retries", "2"]})
    chunks = block.chunk_paths(tmp_path, 100, 130, 10)
    assert [(a, b) for a, b, _ in chunks] == [(100, 110), (110, 120), (120, 130)]
    chunks[1][2].write_text("not even JSON: status must not read it")
    chunks[2][2].with_suffix(".partial.json").write_text("{}")       # a chunk cut short counts as not done
    assert block.status(argparse.Namespace(out=tmp_path)) == 0
    assert "1 of 3 chunks finished" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no block"):
        block.status(argparse.Namespace(out=tmp_path / "none"))


def test_a_block_joins_only_chunks_run_alike(tmp_path):
    for (lo, hi), jobs in (((100, 102), 2), ((102, 104), 1)):      # jobs may differ between chunks
        doc = run_doc(range(lo, hi), [[0.1, 0.05]] * 2, [[0.0, 5.0]] * 2, seeds=[lo, hi], jobs=jobs)
        (tmp_path / f"chunk_{lo}_{hi}.json").write_text(json.dumps(doc))
    config, values = block.joined(tmp_path)
    assert values["random"]["seeds"].tolist() == [100, 101, 102, 103] and config == {"touch": "arm"}
    odd = run_doc([104], [[0.1, 0.05]], [[0.0, 5.0]], seeds=[104, 105], retries=2)
    (tmp_path / "chunk_104_105.json").write_text(json.dumps(odd))
    with pytest.raises(SystemExit, match="not run with the same settings"):
        block.joined(tmp_path)


def test_a_block_reports_every_strategy_and_draws_its_figures(tmp_path, capsys):
    for lo, curves in ((100, [[0.10, 0.08, 0.05], [0.20, 0.10, 0.10]]), (102, [[0.10, 0.09, 0.06]] * 2)):
        doc = run_doc(range(lo, lo + 2), curves, [[0.0, 10.0, 30.0]] * 2, seeds=[lo, lo + 2], per_iteration=5)
        doc["per_scene"]["lookahead"] = run_doc(range(lo, lo + 2), [[a, a * 0.9, a * 0.4] for a, *_ in curves],
                                                [[0.0, 12.0, 40.0]] * 2)["per_scene"]["random"]
        (tmp_path / f"chunk_{lo}_{lo + 2}.json").write_text(json.dumps(doc))
    merged = block.merged(tmp_path)
    assert merged["config"]["scenes"] == 4 and merged["config"]["seeds"] == [100, 104]
    assert [e["probes"] for e in merged["results"]["random"]] == [0, 5, 10]
    assert merged["results"]["random"][-1]["mean"]["abs_rel"] == pytest.approx((0.05 + 0.10 + 0.06 + 0.06) / 4)
    assert merged["probing_seconds"]["lookahead"]["mean"] == pytest.approx([0.0, 12.0, 40.0])
    figures = tmp_path / "figures"
    assert block.report(argparse.Namespace(out=tmp_path, planner="lookahead", baselines="random",
                                           figures=figures)) == 0
    out = capsys.readouterr().out
    assert "| random | 0.0675 | 0.0500 | -0.0175 ± " in out and "| 0.125 | -25.9 % |" in out   # Wilcoxon: 4 of 4
    # random's AbsRel per scene 0 -> budget: -50 %, -50 %, -40 %, -40 %: mean -45 %; 8 contacts of 10 attempts
    assert "| random | 0.1250 | 0.0675 | -45.0 ± " in out and "| 10.0 | 8.0 | 30.0 |" in out
    assert "| lookahead | 0.1250 | 0.0500 | -60.0 ± 0.0 % |" in out     # the same change on every scene
    assert_figure(figures / "metrics_vs_probes.png", (1352, 520), (1, 2))
    assert_figure(figures / "metrics_vs_seconds.png", (1352, 520), (1, 2))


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
