"""One rule for every subcommand: Python warnings print as `warning: ...` lines (no file and line), and `probemde
session` refuses a training scene as `probemde benchmark` does (one line, exit 2). The exit code of a stop signal
under --keep-alive: tests/ros/test_session.py."""
import os
import subprocess
import sys

import pytest

from helpers import exhaustive_frame, hand_probes, tiny_ensemble
from rclpy_bags import write_bag

ENV = {**os.environ, "PROBEMDE_NO_PROGRESS": "1"}


def probemde(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "probemde_nodes.cli", *map(str, args)], capture_output=True,
                          text=True, env=ENV, timeout=300)


def test_a_python_warning_prints_as_one_warning_line(tmp_path):
    # a lab's exhaustive bag cut short (no summary): the bag reader warns with warnings.warn, eval goes on
    frame = exhaustive_frame()
    bag = write_bag(tmp_path / "lab.mcap", frame, hand_probes(frame, 30), session_res=(32, 32))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bag.read_bytes()[:-200])
    weights = tiny_ensemble(tmp_path / "tiny", resolution=(32, 32))
    done = probemde("eval", cut, "--protocol", "exhaustive", "--weights", weights, "--iterations", "1",
                    "--per-iteration", "3", "--strategies", "random")
    assert done.returncode == 0, done.stderr[-3000:]
    warned = [ln for ln in done.stderr.splitlines() if "truncated" in ln]
    assert len(warned) == 1 and warned[0].startswith("warning: bag truncated: "), done.stderr
    assert "Warning:" not in done.stderr and ".py:" not in done.stderr, done.stderr


@pytest.mark.parametrize("seed, where", [(1, "a train scene"), (150000, "in no split's range")])
def test_session_refuses_a_scene_that_is_not_held_out(seed, where):
    done = probemde("session", "--seed", seed)
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines() == [done.stderr.strip()] and "Traceback" not in done.stderr, done.stderr
    assert f"scene seed {seed} is {where}" in done.stderr and "test 200000:210000" in done.stderr, done.stderr


def test_session_takes_validation_and_test_scenes():
    from probemde_nodes.cli.session import check_held_out

    for seed in (100000, 109999, 200000, 209999):
        check_held_out(seed)


def test_a_session_with_an_external_camera_claims_no_simulated_seed_and_passes_ros_args(tmp_path, monkeypatch,
                                                                                          capsys):
    """`probemde session --no-sim-camera`: the header and session.json name an external camera, no simulated seed
    or camera size; `--ros-args ...` after the options reaches the session (for every node) and not argparse."""
    import json
    from types import SimpleNamespace

    from probemde_core.evaluation.session_record import SessionAssembler
    from probemde_nodes import session_runner
    from probemde_nodes.cli import main as cli_main

    seen = {}

    def run_session(opts, on_snapshot, log=print):
        seen["opts"] = opts
        return SimpleNamespace(assembler=SessionAssembler(expect_ground_truth=False), arm_status={}), {}

    monkeypatch.setattr(session_runner, "run_session", run_session)
    assert cli_main(["session", "--no-sim-camera", "--out", str(tmp_path), "--ros-args", "-p",
                     "mde_server:device:=cpu"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "external camera" in header and "seed" not in header, header
    config = json.loads((tmp_path / "session.json").read_text())["config"]
    assert config["seed"] is None and config["camera_source"] == "external" and config["camera_size"] is None
    assert not seen["opts"].sim_camera and seen["opts"].ros_args == ("-p", "mde_server:device:=cpu")
