"""The tools behind the pre-registered block and paired run comparisons (bench/): a block refuses another plan and
counts its chunks without reading them, joins only chunks run alike, and runs are paired at equal simulated time."""
import argparse
import json

import numpy as np
import pytest

from bench import block, compare_runs

PLAN = {"seeds": [100, 130], "chunk": 10, "benchmark_args": ["--probe", "arm"]}


def run_doc(scenes, curves, seconds, **config):
    """A benchmark JSON's parts these tools read: per scene, AbsRel and RMSE per iteration and probing seconds."""
    metrics = [[{"abs_rel": a, "rmse": a / 40} for a in curve] for curve in curves]
    return {"config": {"touch": "arm", **config},
            "per_scene": {"random": {"seeds": list(scenes), "metrics": metrics, "probing_s": seconds}}}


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
