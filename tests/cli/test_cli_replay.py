"""`probemde replay` from the command line: bad input is one line, before any DDS is started; a bag whose schemas
name Python modules imports nothing, in replay as in eval (a bag is data).

Replay over real DDS is tested in tests/ros/test_replay.py."""
import sys

import pytest

from probemde_core.evaluation.session_metrics import REQUIRED
from probemde_nodes.cli import main

from helpers import CRAFTED_TYPES, MARKER_PACKAGE, crafted_bag, marker_package
from rclpy_bags import replay_bag, session_bag


@pytest.fixture
def bag(tmp_path):
    return replay_bag(tmp_path)


def test_replay_bad_input_is_one_line_error(tmp_path, bag, capsys):
    notbag = tmp_path / "x.mcap"
    notbag.write_text("not a bag")
    path, _, _ = bag
    for args, needle in [((notbag,), "not an MCAP file"), ((tmp_path / "nope",), "does not exist"),
                         ((path, "--topics", "/probemde/variance"), "has no topic /probemde/variance")]:
        assert main(["replay", *map(str, args)]) == 2
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if "error:" in ln]
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err


@pytest.fixture
def marker(tmp_path, monkeypatch):
    """The marker package importable (on sys.path), and the file its import would write."""
    marker = marker_package(tmp_path / "site")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    yield marker
    assert not marker.exists() and MARKER_PACKAGE not in sys.modules, "a module a bag names was imported"


@pytest.mark.parametrize("topics", [(), ("--topics", "/thing", "/idle")])
def test_replay_of_a_bag_naming_only_modules_imports_nothing(tmp_path, marker, capsys, topics):
    bag = crafted_bag(tmp_path / "crafted.mcap", {"/thing": CRAFTED_TYPES[0], "/idle": CRAFTED_TYPES[1]},
                      string_topic=None)
    assert main(["replay", str(bag), "--delay", "0", *topics]) == 2          # nothing left: no DDS started
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if "warning: skipped topic" in ln]
    assert len(warnings) == 2 and "Traceback" not in err, err
    for (topic, type_name), line in zip(sorted({"/thing": CRAFTED_TYPES[0], "/idle": CRAFTED_TYPES[1]}.items()),
                                        warnings):
        assert f"'{topic}'" in line and f"'{type_name}'" in line, line
    (error,) = [ln for ln in err.splitlines() if "error:" in ln]
    assert "nothing to replay" in error


def test_eval_of_a_bag_naming_modules_skips_those_channels_and_imports_nothing(tmp_path, marker, capsys):
    good = session_bag(tmp_path / "good", 2)
    crafted = session_bag(tmp_path / "crafted", 2, crafted={"/camera/image_raw": CRAFTED_TYPES[0],
                                                            "/probemde/markers": CRAFTED_TYPES[1]})
    assert main(["eval", str(good)]) == 0
    expected = capsys.readouterr().out
    assert main(["eval", str(crafted)]) == 0
    out, err = capsys.readouterr()
    warnings = [ln for ln in out.splitlines() if ln.startswith("warning:")]
    assert warnings == [f"warning: skipped topic '/camera/image_raw': its message type '{CRAFTED_TYPES[0]}' is not "
                        "one of the allowed ROS 2 message packages (a bag's types are never imported)"], out
    rows = [ln for ln in out.splitlines() if ln.startswith("| ")]
    assert len(rows) == 4 and rows == [ln for ln in expected.splitlines() if ln.startswith("| ")]   # header + 2
    # a required topic of another type: one error line
    bad = crafted_bag(tmp_path / "bad.mcap", {t: CRAFTED_TYPES[1] for t in REQUIRED}, string_topic=None)
    assert main(["eval", str(bad)]) == 2
    err = capsys.readouterr().err
    (line,) = [ln for ln in err.splitlines() if "error:" in ln]
    assert REQUIRED[0] in line and CRAFTED_TYPES[1] in line and "Traceback" not in err, err
