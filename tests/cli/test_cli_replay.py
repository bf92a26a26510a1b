"""`probemde replay` from the command line: bad input is one line, before any DDS is started.

Replay over real DDS is tested in tests/ros/test_replay.py."""
import pytest

from probemde_nodes.cli import main

from rclpy_bags import replay_bag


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
