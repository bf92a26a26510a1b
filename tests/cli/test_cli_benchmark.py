"""`probemde benchmark` from the command line on tiny test scenes with a small randomly initialised ensemble.

The benchmark itself (no CLI) is tested in tests/core/test_benchmark.py."""
import json

import pytest
import torch

from probemde_core.config import split_seed_ranges

from helpers import assert_figure, tiny_ensemble

RES = (32, 32)
TEST_LO = split_seed_ranges()["test"][0]
SEEDS = [TEST_LO, TEST_LO + 1]


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("ens"), RES)


def _cli(argv):
    from probemde_nodes.cli import main

    return main(argv)


def test_cli_end_to_end(weights, tmp_path, capsys):
    out = tmp_path / "out"
    rc = _cli(["benchmark", "--weights", str(weights), "--seeds", f"{SEEDS[0]}:{SEEDS[0] + 2}",
               "--iterations", "2", "--per-iteration", "3", "--strategies", "no_sparse,random,probemde",
               "--planner-option", "probemde.iterations=30", "--uncertainty", "log_depth", "--jobs", "2",
               "--json", str(out / "b.json"),
               "--markdown", str(out / "b.md"), "--figure", str(out / "fig4.png"),
               "--figure-seed", str(SEEDS[0] + 5), "--plots", str(out / "plots")])
    assert rc == 0
    doc = json.loads((out / "b.json").read_text())
    assert list(doc["results"]) == ["no_sparse", "random", "probemde"]
    assert [e["probes"] for e in doc["results"]["probemde"]] == [0, 3, 6]
    assert doc["config"]["planner_config"]["probemde"] == {"iterations": 30}
    assert doc["config"]["uncertainty"] == "log_depth" and doc["config"]["jobs"] == 2
    assert "Table" not in capsys.readouterr().err
    md = (out / "b.md").read_text()
    assert "RMSE (mm)" in md and "Uncertainty quality" in md and "delta method" in md
    assert "Timing (2 scenes at a time, one process and torch thread each)" in md
    uq = doc["uncertainty"]
    assert list(uq["strategies"]) == ["random", "probemde"] and "delta method" in uq["variance"]
    assert [e["probes"] for e in uq["strategies"]["probemde"]["entries"]] == [0, 3, 6]
    assert len(doc["per_scene"]["random"]["u_total"]) == 2 and "uncertainty" not in doc["per_scene"]["no_sparse"]
    assert_figure(out / "fig4.png", (1365, 858), (2, 3), min_ink=0.4, min_colour=0.15)      # six image panels
    for f, size_px, panels in (("metrics_vs_probes", (1352, 520), (1, 2)), ("planning_time", (845, 494), (1, 1)),
                               ("calibration", (1430, 572), (1, 2))):
        assert_figure(out / "plots" / f"{f}.png", size_px, panels)


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "0:2"], "outside the test range"),
    (["--figure", "F.png", "--figure-seed", "3"], "outside the test range"),
    (["--strategies", "random", "--planner-option", "probemde.step_size=0.1"], "not a benchmarked planner"),
    (["--strategies", "random", "--figure", "F.png"], "--figure-strategy probemde is not among"),
    (["--planner-option", "probemde.stepsize=0.1", "--iterations", "1"], "no option stepsize"),
    (["--strategies", "random", "--min-gain", "1e-9"], "--min-gain needs probing times"),
    (["--strategies", "random", "--arm-order", "given", "--arms", "left"], "--arm-order, --arms: arm options"),
    (["--strategies", "random", "--arm-transit", "channel"], "--arm-transit: arm options"),
    # option values of the wrong kind, refused before the ensemble loads (issue 36: a TypeError traceback)
    (["--planner-option", "probemde.step_size={bad"], "planner 'probemde' option step_size = '{bad' is not a finite"),
    (["--strategies", "lookahead", "--planner-option", "lookahead.candidates=NaN"], "candidates = nan is not an int"),
])
def test_cli_user_errors(weights, tmp_path, capsys, argv, message):
    argv = [a.replace("F.png", str(tmp_path / "f.png")) for a in argv]
    rc = _cli(["benchmark", "--weights", str(weights), "--seeds", f"{SEEDS[0]}:{SEEDS[0] + 1}"] + argv)
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err


def test_cli_missing_weights_and_rgb_only(tmp_path, capsys):
    rc = _cli(["benchmark", "--weights", str(tmp_path / "nope"), "--seeds", f"{SEEDS[0]}:{SEEDS[0] + 1}"])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
    no_rgb = tiny_ensemble(tmp_path / "ens", RES, members=2, rgb_only=False)
    rc = _cli(["benchmark", "--weights", str(no_rgb), "--seeds", f"{SEEDS[0]}:{SEEDS[0] + 1}"])
    assert rc == 2 and "no RGB-only model" in capsys.readouterr().err


def test_cli_bad_arguments_exit_2(capsys):
    for argv in (["--strategies", "best"], ["--seeds", "5"], ["--per-iteration", "0"], ["--uncertainty", "m2"],
                 ["--jobs", "0"], ["--device", "tpu"], ["--generator-seed", str(2**63)], ["--seeds", f"0:{2**40}"]):
        with pytest.raises(SystemExit) as exc:
            _cli(["benchmark"] + argv)
        assert exc.value.code == 2
    assert "unknown strategy 'best'" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA GPU is there: --device cuda is valid")
def test_cli_refuses_cuda_without_a_gpu(weights, capsys):
    rc = _cli(["benchmark", "--weights", str(weights), "--seeds", f"{SEEDS[0]}:{SEEDS[0] + 1}", "--device", "cuda"])
    err = capsys.readouterr().err
    assert rc == 2 and "--device cuda was asked for but no CUDA GPU is available" in err and "Traceback" not in err


def test_cli_arm_probing_reports_attempts_contacts_and_simulated_seconds(weights, tmp_path):
    out = tmp_path / "arm"
    rc = _cli(["benchmark", "--weights", str(weights), "--seeds", f"{SEEDS[0]}:{SEEDS[0] + 1}", "--iterations", "2",
               "--per-iteration", "3", "--strategies", "random,lookahead", "--probe", "arm", "--arm-order", "given",
               "--min-gain", "1.0", "--arm-margin-std", "0.5", "--arm-transit", "channel",
               "--json", str(out / "b.json"), "--markdown", str(out / "b.md"), "--plots", str(out / "plots")])
    assert rc == 0
    doc = json.loads((out / "b.json").read_text())
    assert (out / "plots" / "metrics_vs_seconds.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"   # error vs seconds
    # --min-gain 1 m^2/s: no fall of U_total is that fast, so the strategy stops after its first iteration
    assert doc["config"]["arm_order"] == "given" and doc["attempts"]["random"] == [0.0, 3.0, 3.0]
    assert doc["config"]["planner_config"]["lookahead"] == {"relative": True}   # the option chosen for arm touches
    assert doc["config"]["arms"] == "both"                 # the default: both arms of the Virtuoso system
    assert doc["config"]["arm_margin_std"] == 0.5 and "arm_stop_depths" not in doc["config"]
    assert doc["config"]["arm_transit"] == "channel"
    seconds = doc["probing_seconds"]["random"]["mean"]
    assert seconds[0] == 0.0 and seconds[1] > 1.0 and seconds[2] == seconds[1]   # probes take simulated seconds
    scene = doc["per_scene"]["random"]                      # one scene: its own figures are the means
    assert scene["probing_s"] == [seconds] and scene["attempts"] == [doc["attempts"]["random"]]
    assert scene["contacts"] == [doc["contacts"]["random"]]
    md = (out / "b.md").read_text()
    assert "Probing cost" in md and doc["config"]["min_gain_m2_per_s"] == 1.0
    assert doc["stops"]["random"] == {"scenes": 1, "mean_iterations": 1.0, "reasons": ["gain"]}
    assert "Stopped before the budget: Random Selection on 1 scene(s)" in md
    assert sum(doc["outcomes"]["random"].values()) == 3      # how each of the 3 attempts ended (contact, ...)
    assert "How the probes ended (all scenes; " in md
    stops = doc["safety_stops"].get("random", {})          # safety stops by what they prevented, if any
    assert sum(stops.values()) == doc["outcomes"]["random"].get("safety_stop", 0)
