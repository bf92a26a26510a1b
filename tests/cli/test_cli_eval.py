"""`probemde eval BAG` (protocol session) on damaged bags: a corrupt chunk or summary, or a malformed message,
gives 'warning:' lines and the metrics of what could be read (exit 0), or one error line (exit 2) when no
completed iteration is left - never a traceback. Repairing bags: tests/cli/test_cli_bag.py."""
import json

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import SeekingReader
from rclpy.serialization import serialize_message

from probemde_nodes.cli import main

from rclpy_bags import session_bag

ITERATIONS = 6


def _eval(path, capsys, *extra):
    rc = main(["eval", str(path), *extra])
    out, err = capsys.readouterr()
    assert "Traceback" not in err, err
    return rc, out, err


def _rows(out):
    return [ln for ln in out.splitlines() if ln.startswith("| ") and not ln.startswith(("| probes", "| ---"))]


def _mcap(path):
    return path / f"{path.name}_0.mcap"


def _flip(path, offset, n=8):
    data = bytearray(path.read_bytes())
    for i in range(offset, offset + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _chunks(path):
    with open(_mcap(path), "rb") as fh:
        return SeekingReader(fh).get_summary().chunk_indexes


def test_eval_of_a_bag_with_a_corrupt_chunk_warns_and_scores_the_rest(tmp_path, capsys):
    good = session_bag(tmp_path / "good", ITERATIONS)
    rc, out, _ = _eval(good, capsys)
    assert rc == 0 and len(_rows(out)) == ITERATIONS and "warning" not in out
    bad = session_bag(tmp_path / "bad", ITERATIONS)
    chunks = _chunks(bad)
    assert len(chunks) >= 4
    middle = chunks[len(chunks) // 2]
    _flip(_mcap(bad), middle.chunk_start_offset + middle.chunk_length // 2)
    rc, out, _ = _eval(bad, capsys, "--json", str(tmp_path / "r.json"))
    assert rc == 0, out                                            # exit 0: metrics of the iterations left
    warning = [ln for ln in out.splitlines() if ln.startswith("warning:")]
    assert len(warning) == 1 and "skipped 1 corrupt chunk(s)" in warning[0], out
    rows = _rows(out)
    assert 0 < len(rows) < ITERATIONS and set(rows) <= set(_rows(_eval(good, capsys)[1]))
    assert json.loads((tmp_path / "r.json").read_text())["warnings"] == [warning[0][len("warning: "):]]


def test_eval_of_a_bag_with_every_chunk_corrupt_is_one_error_line(tmp_path, capsys):
    bad = session_bag(tmp_path / "bad", 2)
    for c in _chunks(bad):
        _flip(_mcap(bad), c.chunk_start_offset + c.chunk_length // 2)
    rc, _, err = _eval(bad, capsys)
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert rc == 2 and len(lines) == 1, err                        # exit 2: nothing left to score
    assert "no completed planning iteration" in lines[0] and "corrupt chunk" in lines[0]


def test_eval_of_a_bag_with_a_corrupt_summary_reads_it_whole(tmp_path, capsys):
    good = session_bag(tmp_path / "good", ITERATIONS)
    bad = session_bag(tmp_path / "bad", ITERATIONS)
    data = _mcap(bad).read_bytes()
    summary_start = int.from_bytes(data[-8 - 20:-8 - 12], "little")
    _flip(_mcap(bad), summary_start + 30, n=64)
    rc, out, _ = _eval(bad, capsys)
    assert rc == 0
    assert "warning: bag damaged" in out and "fails its CRC check" in out
    assert _rows(out) == _rows(_eval(good, capsys)[1])            # every iteration, the same numbers


def _status(name, phase, values):
    return DiagnosticArray(status=[DiagnosticStatus(name=name, message=phase,
                                                    values=[KeyValue(key=k, value=v) for k, v in values.items()])])


def test_eval_skips_a_malformed_status_and_counts_it(tmp_path, capsys):
    good = session_bag(tmp_path / "good", ITERATIONS)
    expected = _rows(_eval(good, capsys)[1])
    # a planner status that breaks the contract (no probes in phase 'probing', iteration not a number) ...
    broken = serialize_message(_status("probemde/probe_planner", "probing", {"strategy": "probemde",
                                                                            "iteration": "two"}))
    # ... and one whose CDR does not decode (its status name is not UTF-8)
    garbled = serialize_message(_status("probemde/xxxxxxx", "probing", {})).replace(b"probemde/xxxxxxx", b"\xff" * 16)
    for name, extra, needle in (("broken", broken, "iteration"), ("garbled", garbled, "cannot decode")):
        bag = session_bag(tmp_path / name, ITERATIONS, extra_statuses=[extra])
        rc, out, _ = _eval(bag, capsys, "--json", str(tmp_path / f"{name}.json"))
        assert rc == 0, out
        assert "1 malformed message(s) skipped" in out
        (warning,) = [ln for ln in out.splitlines() if ln.startswith("warning:")]
        assert "skipped 1 malformed message(s) (1 on /probemde/status)" in warning and needle in warning, warning
        assert _rows(out) == expected                              # the rest of the bag scores as before
        assert json.loads((tmp_path / f"{name}.json").read_text())["skipped_messages"] == {"/probemde/status": 1}


def test_eval_of_a_bag_with_garbage_metadata_is_one_error_line_naming_the_repair(tmp_path, capsys):
    bag = session_bag(tmp_path / "bag", 2)
    (bag / "metadata.yaml").write_bytes(b"rosbag2_bagfile_information: [\x00\xff")
    rc, _, err = _eval(bag, capsys)
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert rc == 2 and len(lines) == 1 and len(err.strip().splitlines()) == 1, err
    assert "not a valid rosbag2 metadata file" in lines[0] and "probemde bag repair" in lines[0]
