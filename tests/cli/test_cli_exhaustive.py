"""`probemde eval BAG --protocol exhaustive` from the command line: bad input is one clear line and writes
nothing; options of the other protocol are refused. The bags hold real rclpy-serialized messages (no DDS).

The protocol's core is tested in tests/core/test_exhaustive.py, the end to end session in
tests/ros/test_exhaustive_session.py."""
import json

import numpy as np
import pytest

from probemde_nodes.cli import main as cli_main

from helpers import exhaustive_frame, hand_probes, tiny_ensemble
from rclpy_bags import write_bag


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tiny_ensemble(tmp_path_factory.mktemp("ens") / "tiny", resolution=(32, 32))


@pytest.fixture(scope="module")
def frame():
    return exhaustive_frame()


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


def test_without_weights_the_replay_reads_the_contacts_with_the_arm_touch_ensemble(tmp_path, frame, weights,
                                                                                   monkeypatch):
    """Recorded contacts are an arm's touches: with no --weights the replay loads ensemble.ARM_TOUCH_WEIGHTS (here
    the tiny 32x32 one; the 128x128 default would refuse the 32x32 recording) and plans with the arm-touch
    options."""
    from probemde_core.model import ensemble
    from probemde_core.planning.lookahead import LookaheadPlanner
    monkeypatch.delenv(ensemble.WEIGHTS_ENV, raising=False)
    monkeypatch.setattr(ensemble, "ARM_TOUCH_WEIGHTS", str(weights))
    monkeypatch.setattr(LookaheadPlanner, "arm_touch_options", {"candidates": 8})
    bag = write_bag(tmp_path / "in.mcap", frame, hand_probes(frame, 40), session_res=(32, 32))
    out = tmp_path / "r.json"
    rc = cli_main(["eval", str(bag), "--protocol", "exhaustive", "--iterations", "1",
                   "--strategies", "random,lookahead", "--json", str(out)])
    assert rc == 0
    config = json.loads(out.read_text())["config"]
    assert config["weights"] == str(weights)
    assert config["planner_options"] == {"lookahead": {"candidates": 8}}


def test_a_compressed_distorted_cameras_bag_is_read_as_the_server_saw_it(tmp_path, frame):
    """A lab's camera: PNG images on /camera/image_raw/compressed and a plumb_bob calibration. The exhaustive
    protocol reads the image (PNG: the raw one to the bit) and undistorts it onto the pinhole camera of K, as the
    MDE server did, in which the contacts are; a bag of the raw, undistorted images gives the same probe set."""
    from dataclasses import replace

    from probemde_core.camera_calibration import CameraCalibration, Undistorter
    from probemde_core.evaluation.exhaustive import load_probe_set

    probes = hand_probes(frame, 20)
    plain = load_probe_set(write_bag(tmp_path / "raw.mcap", frame, probes))
    png = load_probe_set(write_bag(tmp_path / "png.mcap", frame, probes, compressed="png"))
    assert (png.rgb == plain.rgb).all() and png.camera == plain.camera
    lens = replace(CameraCalibration.from_pinhole(frame.camera), d=(-0.2, 0.05, 0.0, 0.0, 0.0))
    distorted = load_probe_set(write_bag(tmp_path / "lens.mcap", frame, probes, compressed="png", calibration=lens))
    assert distorted.camera == frame.camera                  # the undistorted camera: K, no distortion
    assert (distorted.rgb == Undistorter(lens)(frame.rgb)).all() and not (distorted.rgb == frame.rgb).all()
    assert np.allclose(distorted.uv, plain.uv) and np.allclose(distorted.depth_m, plain.depth_m)
