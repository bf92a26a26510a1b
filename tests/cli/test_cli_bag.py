"""`probemde bag repair`: a bag a killed recorder left (MCAP without summary or footer, no metadata.yaml) or a
damaged one becomes a finished bag next to it, which our reader, the mcap library and rosbags open; bad input is
one line and exit 2, and so is a destination that is not a new path outside the source. Damaged bags read by eval
and replay: tests/cli/test_cli_eval.py, tests/ros/test_replay.py."""
import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import yaml
from mcap.reader import SeekingReader
from probemde_core.wire.bag import BagTruncatedWarning, bag_info, read_bag
from probemde_nodes.cli import main
from rosbags.rosbag2 import Reader as RosbagsReader

#: a recorder that writes 10 messages to disk, 5 more it never flushes, then waits to be killed
RECORDER = textwrap.dedent("""
    import struct, sys, time
    from probemde_core.wire.bag import BagWriter
    T0 = 1_700_000_000_000_000_000
    def string(text):
        raw = text.encode()
        return b"\\x00\\x01\\x00\\x00" + struct.pack("<I", len(raw) + 1) + raw + b"\\x00"
    w = BagWriter(sys.argv[1], flush_interval_s=float("inf"))
    for k in range(15):
        w.add_message("/chatter", "std_msgs/msg/String", string(f"hello {k}"), T0 + k * 10_000_000)
        w.add_message("/count", "std_msgs/msg/Float64", b"\\x00\\x01\\x00\\x00" + struct.pack("<d", k),
                      T0 + k * 10_000_000 + 1)
        if k == 4:
            w.flush()
    print("ready", flush=True)
    time.sleep(60)
""")


def killed_recorder_bag(tmp_path):
    """A bag directory whose recorder was SIGKILLed after flushing 10 of its 30 messages."""
    path = tmp_path / "session"
    proc = subprocess.Popen([sys.executable, "-c", RECORDER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    return path


def _state(path):
    """Every file under ``path`` (or ``path`` itself) with its bytes' digest and its mtime."""
    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    return {str(f): (hashlib.sha256(f.read_bytes()).hexdigest(), f.stat().st_mtime_ns) for f in files}


def test_repair_turns_a_killed_recorders_bag_into_a_finished_bag(tmp_path, capsys):
    src = killed_recorder_bag(tmp_path)
    assert not (src / "metadata.yaml").exists()
    assert bag_info(src).truncated
    before = _state(src)
    assert main(["bag", "repair", str(src), "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    dst = tmp_path / "session_repaired"                      # next to the input, which is unchanged
    assert f"-> '{dst}'" in out and _state(src) == before
    assert "recovered 10 messages on 2 topics" in out
    assert "/chatter (std_msgs/msg/String): 5" in out and "/count (std_msgs/msg/Float64): 5" in out
    assert "lost: bag truncated" in out and "had not yet written to disk" in out
    info = bag_info(dst)                                     # our reader: complete, nothing damaged
    assert not info.damaged and info.message_count == 10
    with pytest.warns(BagTruncatedWarning):
        originals = [m.data for m in read_bag(src)]
    assert [m.data for m in read_bag(dst)] == originals
    with open(dst / "session_repaired_0.mcap", "rb") as fh:  # summary, chunk indexes and footer
        summary = SeekingReader(fh).get_summary()
    assert summary.statistics.message_count == 10 and summary.chunk_indexes
    meta = yaml.safe_load((dst / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["message_count"] == 10
    assert meta["relative_file_paths"] == ["session_repaired_0.mcap"]
    with RosbagsReader(dst) as reader:                       # rosbags reads rosbag2's metadata.yaml itself
        assert reader.message_count == 10
        assert {c.topic: c.msgcount for c in reader.connections} == {"/chatter": 5, "/count": 5}
        assert sum(1 for _ in reader.messages()) == 10
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["message_count"] == 10 and report["topics"] == {"/chatter": 5, "/count": 5}
    # a second repair does not overwrite the first
    assert main(["bag", "repair", str(src)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "Traceback" not in err


def test_repair_of_a_corrupt_chunk_says_what_was_skipped(tmp_path, capsys):
    src = killed_recorder_bag(tmp_path)
    assert main(["bag", "repair", str(src), "--out", str(tmp_path / "good")]) == 0
    mcap = tmp_path / "good" / "good_0.mcap"
    with open(mcap, "rb") as fh:
        (chunk,) = SeekingReader(fh).get_summary().chunk_indexes
    data = bytearray(mcap.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    mcap.write_bytes(bytes(data))
    capsys.readouterr()
    # its only chunk is lost: nothing is left to write, said in one line, and no copy is left behind
    assert main(["bag", "repair", str(tmp_path / "good"), "--out", str(tmp_path / "copy")]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "corrupt chunk" in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "copy").exists()


def _not_a_bag(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_text("not a bag")
    return path


@pytest.mark.parametrize("make, needle", [(lambda p: p / "missing", "does not exist"),
                                          (_not_a_bag, "not an MCAP file")])
def test_repair_bad_input_is_one_line_error(tmp_path, capsys, make, needle):
    path = make(tmp_path)
    assert main(["bag", "repair", str(path)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    assert not any(p.name.endswith("_repaired") for p in tmp_path.iterdir())


def _destinations(tmp_path, src):
    """(what --out is, DST, the error's words) for every destination repair must refuse; made on the disk."""
    (tmp_path / "file").write_text("keep me")
    (tmp_path / "empty").mkdir()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.mcap").write_bytes(b"keep me")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "into_source").symlink_to(src / "extra.mcap" if src.is_dir() else src)
    (tmp_path / "to_dir").symlink_to(tmp_path / "empty", target_is_directory=True)
    (tmp_path / "alias").symlink_to(tmp_path, target_is_directory=True)
    same = tmp_path / "alias" / src.relative_to(tmp_path)
    inside = [] if src.is_file() else [("inside the source, a file", src / "extra.mcap", "is inside the bag"),
                                       ("inside the source, a bag", src / "sub" / "copy", "is inside the bag"),
                                       ("inside it by a linked parent", same / "x.mcap", "is inside the bag")]
    return [("the source", src, "is the bag being repaired"),
            ("the source by a linked parent", same, "is the bag being repaired"), *inside,
            ("an existing file", tmp_path / "file", "already exists (a file)"),
            ("an existing empty directory", tmp_path / "empty", "already exists (an empty directory)"),
            ("an existing directory", tmp_path / "full", "already exists (a directory)"),
            ("a dangling symbolic link", tmp_path / "dangling", "is a dangling symbolic link"),
            ("a dangling link into the source", tmp_path / "into_source", "symbolic link"),
            ("a link to a directory", tmp_path / "to_dir", "is a symbolic link")]


@pytest.mark.parametrize("layout", ["directory", "file"])
def test_repair_refuses_a_destination_in_or_over_its_source_an_existing_path_or_a_link(tmp_path, capsys, layout):
    """Each refused in one line with exit 2, before anything is written: the source keeps its bytes and mtimes,
    nothing appears beside or behind the destination (a dangling link's target neither)."""
    src = killed_recorder_bag(tmp_path)
    if layout == "file":
        src = src / "session_0.mcap"
    cases = _destinations(tmp_path, src)
    before, around = _state(src), sorted(tmp_path.rglob("*"))
    for what, dst, needle in cases:
        assert main(["bag", "repair", str(src), "--out", str(dst)]) == 2, what
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if "error:" in ln]
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, (what, err)
        assert _state(src) == before and sorted(tmp_path.rglob("*")) == around, what
    assert (tmp_path / "file").read_text() == "keep me" and (tmp_path / "full" / "x.mcap").read_bytes() == b"keep me"
    assert main(["bag", "repair", str(src), "--out", str(tmp_path / "new")]) == 0     # a new path is fine
    assert bag_info(tmp_path / "new").message_count == 10 and _state(src) == before
