"""`probemde run` and `--engine ray`: the benchmark on a local Ray instance gives the local engine's rows to the
last bit; a run directory is planned before its first row, keeps every row once when one of its Ray workers is
killed or its driver is killed and resumed, equals an uninterrupted run, and refuses rows or machines whose code,
configs, weights, precision or numerics differ from the plan (naming what differs)."""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import assert_figure
from probemde_core.config import CONFIG_ENV, config_dir
from probemde_core.evaluation import run_dir
from probemde_core.model.ensemble import resolve_ensemble_dir
from probemde_nodes.cli import main

pytest.importorskip("ray")

SEEDS = "200000:200006"
SMALL = ["--weights", "cpu", "--strategies", "random,probemde", "--iterations", "2", "--per-iteration", "3"]
PROBEMDE = [sys.executable, "-m", "probemde_nodes.cli"]


def probemde(args, capsys) -> tuple[int, str, str]:
    try:
        code = main([str(a) for a in args])
    except SystemExit as stop:
        code = 0 if stop.code is None else stop.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def plan(out: Path, capsys, seeds: str = SEEDS, small=SMALL, *extra) -> None:
    code, _, err = probemde(["run", "plan", out, "--seeds", seeds, "--planner", "probemde", "--baselines", "random",
                             *extra, "--", *small], capsys)
    assert code == 0, err


def per_scene(doc: dict) -> dict:
    return {s: {k: v for k, v in per.items()} for s, per in doc["per_scene"].items()}


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    """The uninterrupted local benchmark of the run's scenes (two forked workers of one torch thread each)."""
    path = tmp_path_factory.mktemp("local") / "local.json"
    assert main(["benchmark", "--seeds", SEEDS, *SMALL, "--jobs", "2", "--json", str(path)]) == 0
    return json.loads(path.read_text())


def test_the_benchmark_on_a_local_ray_instance_gives_the_local_rows(local_rows, tmp_path, capsys):
    code, out, err = probemde(["benchmark", "--seeds", SEEDS, *SMALL, "--engine", "ray", "--jobs", "2",
                               "--json", tmp_path / "ray.json"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "ray.json").read_text())
    assert doc["config"]["engine"] == "ray" and doc["config"]["jobs"] == 2
    assert per_scene(doc) == per_scene(local_rows)          # every metric of every scene, to the last bit
    assert "Timing (2 scenes at a time on Ray, one process and torch thread each)" in out


def _rows_when(out: Path, enough) -> list[dict]:
    """Wait (bounded) until the run's complete rows satisfy ``enough``."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        rows = run_dir.read_rows(out)
        if enough(rows):
            return rows
        time.sleep(0.05)
    raise AssertionError(f"no such rows in {out} within 300 s")


def _once_each(rows: list[dict]) -> None:
    keys = [(r["seed"], r["strategy"]) for r in rows]
    assert len(keys) == len(set(keys)), "a (scene, strategy) row was written twice"


def test_a_ray_worker_killed_mid_run_loses_and_repeats_no_row(local_rows, tmp_path, capsys):
    out = tmp_path / "run"
    plan(out, capsys)
    proc = subprocess.Popen([*PROBEMDE, "run", "go", str(out), "--engine", "ray", "--jobs", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _rows_when(out, lambda rows: len(run_dir.finished_seeds(rows, ["random", "probemde"])) >= 1)
        workers = subprocess.run(["pgrep", "-s", str(proc.pid), "-f", "ray::_Worker"], capture_output=True,
                                 text=True).stdout.split()
        assert workers, "no Ray worker of the run found"
        os.kill(int(workers[0]), signal.SIGKILL)             # one worker dies with a scene in hand
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr
    rows = run_dir.read_rows(out)
    _once_each(rows)
    assert run_dir.finished_seeds(rows, ["random", "probemde"]) == set(range(200000, 200006))
    assert {r["provenance"]["engine"] for r in rows} == {"ray"}
    code, _, err = probemde(["run", "report", out, "--json", tmp_path / "report.json"], capsys)
    assert code == 0, err
    assert per_scene(json.loads((tmp_path / "report.json").read_text())) == per_scene(local_rows)


def test_a_killed_driver_resumes_where_it_stopped_on_another_engine_to_the_uninterrupted_rows(local_rows, tmp_path,
                                                                                              capsys):
    out = tmp_path / "run"
    plan(out, capsys)
    plan_doc = json.loads((out / "plan.json").read_text())
    assert plan_doc["test"] == "t" and plan_doc["multiplicity"] == "holm" and "Holm-adjusted" in plan_doc["decision"]
    assert all(plan_doc["provenance"][k] for k in ("code", "config", "weights", "precision", "numerics"))
    proc = subprocess.Popen([*PROBEMDE, "run", "go", str(out), "--jobs", "2"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _rows_when(out, lambda rows: len(run_dir.finished_seeds(rows, ["random", "probemde"])) >= 1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    before = run_dir.finished_seeds(run_dir.read_rows(out), ["random", "probemde"])
    assert 1 <= len(before) < 6, "the driver was to be killed mid-run"
    with open(out / run_dir.ROWS_FILE, "ab") as fh:          # and a scene torn as the kill would tear it
        fh.write(b'{"seed": 200005, "strategy": "random", "run": {"metr')
    code, out_text, err = probemde(["run", "status", out], capsys)
    assert code == 0 and f"{len(before)} of 6 scenes finished" in out_text
    code, out_text, err = probemde(["run", "go", out, "--engine", "ray", "--jobs", "2"], capsys)   # on another engine
    assert code == 0, err
    assert "cut" in err and "a scene the last run left unfinished" in err
    rows = run_dir.read_rows(out)
    _once_each(rows)
    assert {r["provenance"]["engine"] for r in rows} == {"local", "ray"}
    code, _, err = probemde(["run", "report", out, "--json", tmp_path / "report.json"], capsys)
    assert code == 0, err
    assert per_scene(json.loads((tmp_path / "report.json").read_text())) == per_scene(local_rows)
    code, out_text, _ = probemde(["run", "go", out], capsys)
    assert code == 0 and "all 6 scenes of" in out_text and "are finished" in out_text


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A small finished run (two scenes), made once for the refusal tests, which copy it."""
    out = tmp_path_factory.mktemp("finished") / "run"
    for args in (["run", "plan", str(out), "--seeds", "200000:200002", "--planner", "probemde", "--baselines",
                  "random", "--", *SMALL], ["run", "go", str(out)]):
        assert main(args) == 0
    return out


@pytest.mark.parametrize("field, value", [("code", "0" * 64), ("config", "1" * 64), ("weights", "2" * 64),
                                          ("precision", "bf16-elsewhere"),
                                          ("numerics", {"torch": "2.13.0", "device": "cpu", "cpu_capability":
                                                        "DEFAULT", "bf16_native": False})])
def test_report_refuses_rows_made_otherwise_and_names_what_differs(finished_run, tmp_path, capsys, field, value):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    rows = run_dir.read_rows(out)
    rows[-1]["provenance"][field] = value                    # the rows of a scene run on another machine or code
    (out / run_dir.ROWS_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows))
    code, _, err = probemde(["run", "report", out], capsys)
    assert code == 2 and err.count("error:") == 1 and "Traceback" not in err
    assert f"{field} differs in 1 scene(s) (200001)" in err


def test_report_refuses_a_changed_plan_and_a_repeated_row(finished_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    figures = tmp_path / "figures"
    code, text, err = probemde(["run", "report", out, "--figures", figures, "--markdown", tmp_path / "r.md"], capsys)
    assert code == 0, err
    assert_figure(figures / "metrics_vs_probes.png", (1352, 520), (1, 2))
    assert (tmp_path / "r.md").read_text() + "\n" == text                  # the printed report, as written
    assert "Decision rule (planned " in text and re.search(r"\| probemde (ties|beats|loses to) random \|$", text, re.M)
    doc = json.loads((out / "plan.json").read_text())
    (out / "plan.json").write_text(json.dumps({**doc, "alpha": 0.2}))       # the rule changed after the rows
    code, _, err = probemde(["run", "report", out], capsys)
    assert code == 2 and "plan differs in 2 scene(s)" in err and "plan.json changed after they were written" in err
    shutil.rmtree(out)
    shutil.copytree(finished_run, out)
    with open(out / run_dir.ROWS_FILE, "a") as fh:
        fh.write(json.dumps(run_dir.read_rows(out)[0]) + "\n")
    code, _, err = probemde(["run", "report", out], capsys)
    assert code == 2 and "scene 200000 has two rows for random" in err


def test_go_refuses_a_machine_whose_configs_or_weights_differ_from_the_plan(tmp_path, capsys, monkeypatch):
    weights = tmp_path / "weights"
    shutil.copytree(resolve_ensemble_dir("cpu"), weights)
    small = ["--weights", str(weights), *SMALL[2:]]
    out = tmp_path / "run"
    plan(out, capsys, "200000:200002", small)
    (weights / "NOTES.txt").write_text("retrained since")                   # other weights than the plan's
    code, _, err = probemde(["run", "go", out], capsys)
    assert code == 2 and "this machine's weights differ from the plan's" in err
    (weights / "NOTES.txt").unlink()
    configs = tmp_path / "config"
    shutil.copytree(config_dir(), configs)
    with open(configs / "arm.yaml", "a") as fh:
        fh.write("\n# edited on this machine\n")
    monkeypatch.setenv(CONFIG_ENV, str(configs))
    config_dir.cache_clear()
    try:
        code, _, err = probemde(["run", "go", out], capsys)
    finally:
        monkeypatch.delenv(CONFIG_ENV)
        config_dir.cache_clear()
    assert code == 2 and "this machine's config differ from the plan's" in err
    assert not (out / run_dir.ROWS_FILE).exists()


def test_plan_refuses_what_is_not_a_plan(tmp_path, capsys):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("")
    cases = [(["--seeds", "200000:200002", "--planner", "probemde", "--baselines", "random", "--", "--seeds", "1:2"],
              "--seeds is the run's to set"),
             (["--seeds", "200000:200002", "--planner", "lookahead", "--baselines", "random", "--", *SMALL],
              "'lookahead' is compared but not benchmarked"),
             (["--seeds", "200000:200002", "--planner", "probemde", "--baselines", "random", "--", "--weights",
               "cpu", "--iterations", "many"], "benchmark arguments after --: argument --iterations")]
    for args, message in cases:
        code, _, err = probemde(["run", "plan", tmp_path / "new", *args], capsys)
        assert code == 2 and message in err and err.count("error:") == 1, err
    code, _, err = probemde(["run", "plan", tmp_path / "used", "--seeds", "200000:200002", "--planner", "probemde",
                             "--baselines", "random", "--", *SMALL], capsys)
    assert code == 2 and "exists and is not an empty directory" in err
    code, _, err = probemde(["run", "go", tmp_path / "nothing"], capsys)
    assert code == 2 and "no run in" in err
    code, _, err = probemde(["benchmark", "--seeds", "200000:200001", "--", "x"], capsys)
    assert code == 2 and "takes no arguments after --" in err
