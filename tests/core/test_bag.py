"""Bag I/O without a ROS runtime: the ros2msg schema text our bags carry, the message types a bag may name (a type
only the bag defines is refused), and damaged bags (a corrupt chunk, a corrupt summary, a garbage metadata.yaml) read as far as they can be.

The schema text is checked against the installed .msg files, the generated message classes' own field
introspection (no rclpy needed) and rosbags' independent parser. Bags of real rclpy-serialized messages, as
rosbag2, rosbags and the mcap library read them: tests/ros/test_bag_rclpy.py.
"""
import re
import struct
import sys
import time
import warnings
from pathlib import Path

import pytest
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from probemde_core.wire.bag import (
    BagDamagedWarning,
    BagError,
    BagMetadataError,
    BagTruncatedWarning,
    BagWriter,
    bag_info,
    decode_cdr,
    message_definition,
    normalize_type_name,
    read_bag,
    recover_bag,
)
from probemde_core.wire.bag.allowlist import allowed_type
from probemde_core.wire.bag.msgdef import DELIMITER
from probemde_core.wire.bag.tf import TF_TYPE
from probemde_core.wire.bag.typestore import jazzy_typestore
from probemde_core.wire.contract import TOPIC_TYPES
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from helpers import CRAFTED_TYPES

JAZZY = get_typestore(Stores.ROS2_JAZZY)
SHARE = Path(sys.prefix) / "share"
T0 = 1_700_000_000_000_000_000


# -- the ros2msg schema text --------------------------------------------------------------------

def _class_deps(type_name):
    """Non-primitive field types of a type, as 'pkg/Type', from its generated Python class's own introspection
    (the rosidl message classes; no rclpy)."""
    pkg, _, name = type_name.replace("/msg/", "/").partition("/")
    cls = getattr(__import__(f"{pkg}.msg", fromlist=[name]), name)
    deps = set()
    for t in cls.get_fields_and_field_types().values():
        t = re.sub(r"^sequence<([^,>]+).*>$", r"\1", t)
        t = re.sub(r"\[\d*\]$", "", t)
        if "/" in t:
            deps.add(t)
    return sorted(deps)


def _expected_order(type_name):
    """rosbag2's order: depth first, dependencies sorted, each once (the top-level type unnamed)."""
    seen, order = set(), []

    def visit(t):
        for d in _class_deps(t):
            if d not in seen:
                seen.add(d)
                order.append(d)
                visit(d)

    visit(type_name)
    return order


def _msg_file(type_name):
    pkg, _, name = type_name.replace("/msg/", "/").partition("/")
    return (SHARE / pkg / "msg" / f"{name}.msg").read_text()


@pytest.mark.parametrize("type_name", [
    "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/PointCloud2",
    "sensor_msgs/msg/JointState", "std_msgs/msg/Float64", "std_msgs/msg/String",
    "diagnostic_msgs/msg/DiagnosticArray", "visualization_msgs/msg/MarkerArray"])
def test_schema_text_is_rosbag2s_concatenated_definition(type_name):
    text = message_definition(type_name)
    blocks = text.split("\n" + "=" * 80 + "\n")
    assert blocks[0] == _msg_file(type_name)                    # top-level type first, no MSG: header
    names = []
    for b in blocks[1:]:
        header, _, body = b.partition("\n")
        assert header.startswith("MSG: ")
        names.append(header[5:])
        assert body == _msg_file(header[5:])                     # each dependency's .msg text verbatim
    assert names == _expected_order(type_name)                  # every dependency once, rosbag2's order
    assert len(set(names)) == len(names)
    for line in text.splitlines():                              # delimiter lines are exactly 80 '='
        if line.startswith("="):
            assert line == "=" * 80
    parsed = get_types_from_msg(text, type_name)                 # valid for an independent parser...
    assert set(parsed) == {type_name} | {n.replace("/", "/msg/") for n in names}
    for t, fields in parsed.items():                             # ...and identical to stock Jazzy types
        assert fields == JAZZY.fielddefs[t], t


def test_schema_text_literal_form_for_header():
    text = message_definition("std_msgs/Header")
    assert text == (_msg_file("std_msgs/Header") + "\n" + DELIMITER + "MSG: builtin_interfaces/Time\n"
                    + _msg_file("builtin_interfaces/Time"))
    assert [ln for ln in message_definition("sensor_msgs/msg/CameraInfo").splitlines() if ln.startswith("MSG:")] \
        == ["MSG: sensor_msgs/RegionOfInterest", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]


# -- reading with our own API ---------------------------------------------------------------------

def test_decode_cdr_refuses_a_type_only_the_bag_defines(tmp_path):
    """A bag's own definition of a type is data: it is copied by repair but never turned into a decoder (rosbags
    would generate and run Python code for it)."""
    definition = "float64 x\nstd_msgs/Header header\n" + DELIMITER + "MSG: std_msgs/Header\n" + \
        _msg_file("std_msgs/Header") + "\n" + DELIMITER + "MSG: builtin_interfaces/Time\n" + \
        _msg_file("builtin_interfaces/Time")
    # CDR by hand: encapsulation header, float64, Time(sec, nanosec), string frame_id 'a'
    data = b"\x00\x01\x00\x00" + struct.pack("<dIII", 1.5, 7, 9, 2) + b"a\x00"
    with BagWriter(tmp_path / "custom.mcap") as w:
        w.add_topic("/custom", "probemde_test/msg/Probe", definition=definition)
        w.add_message("/custom", "probemde_test/msg/Probe", data, T0)
    (m,) = read_bag(tmp_path / "custom.mcap")
    with pytest.raises(BagError, match="'probemde_test/msg/Probe' is not one of the allowed ROS 2 message packages"):
        decode_cdr(m.type_name, m.data)
    assert "probemde_test/msg/Probe" not in jazzy_typestore().fielddefs
    recover_bag(tmp_path / "custom.mcap", tmp_path / "copy")             # repair carries it over as bytes
    (copied,) = read_bag(tmp_path / "copy")
    assert copied.data == data and bag_info(tmp_path / "copy").topics["/custom"].definition == definition


def test_only_message_types_of_the_allowed_packages_are_taken():
    for type_name in {*TOPIC_TYPES.values(), TF_TYPE, "rosgraph_msgs/msg/Clock", "geometry_msgs/PoseStamped"}:
        assert allowed_type(type_name) == normalize_type_name(type_name), type_name
    for type_name in (*CRAFTED_TYPES, "os/msg/system", "sensor_msgs/srv/SetCameraInfo", "sensor_msgs/msg/NoSuch",
                      "rcl_interfaces/msg/Log", "sensor_msgs/msg/Image/x", "", "sensor_msgs.msg.Image", "../x/msg/y"):
        assert allowed_type(type_name) is None, type_name


# -- damaged bags: corrupt chunks, a corrupt summary, garbage metadata.yaml --------------------------

STRING = "std_msgs/msg/String"


def _string_bag(path, n=40, **kw):
    """A bag of ``n`` std_msgs/String messages 1 ms apart, written by BagWriter in many small chunks; their CDR."""
    cls = JAZZY.types[STRING]
    data = [JAZZY.serialize_cdr(cls(data=f"message {k:03d} " + "x" * 60), STRING) for k in range(n)]
    with BagWriter(path, chunk_size=kw.pop("chunk_size", 512), **kw) as w:
        for k, d in enumerate(data):
            w.add_message("/chatter", STRING, d, T0 + k * 1_000_000)
    return data


def test_the_writer_hands_its_messages_to_the_os_by_time_with_no_later_message(tmp_path):
    """What a killed recorder leaves: messages added, then silence; within the flush interval the open file on
    disk holds them all (no message or chunk size had to push them out), and the writer's process can die."""
    path = tmp_path / "open.mcap"
    writer = BagWriter(path, flush_interval_s=0.2)
    try:
        data = [JAZZY.serialize_cdr(JAZZY.types[STRING](data=f"message {k}"), STRING) for k in range(3)]
        for k, d in enumerate(data):
            writer.add_message("/chatter", STRING, d, T0 + k)
        added = time.monotonic()

        def on_disk():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", BagTruncatedWarning)
                try:
                    return [m.data for m in read_bag(path)]
                except BagError:                # nothing written yet, not even the header
                    return []

        while on_disk() != data and time.monotonic() < added + 10:
            time.sleep(0.01)
        assert on_disk() == data and time.monotonic() - added < 2.0
    finally:
        writer.close()
    with pytest.raises(BagError, match="flush interval must be positive"):
        BagWriter(tmp_path / "never.mcap", flush_interval_s=0)


def _summary(mcap_path):
    with open(mcap_path, "rb") as fh:
        return SeekingReader(fh).get_summary()


def _chunk_messages(mcap_path, index):
    """The CDR of the messages in one chunk (read with the mcap library), to know what damaging it loses."""
    with open(mcap_path, "rb") as fh:
        fh.seek(index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(fh))
    return [r.data for r in breakup_chunk(chunk) if isinstance(r, Message)]


def _flip(path, offset, n=8):
    """Invert ``n`` bytes of a file from ``offset`` on (bit rot, a bad sector)."""
    data = bytearray(path.read_bytes())
    for i in range(offset, offset + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
@pytest.mark.parametrize("where", ["compressed data", "record header"])
def test_a_corrupt_chunk_is_skipped_and_counted_the_rest_read_in_order(tmp_path, compression, where):
    if compression == "zstd":
        pytest.importorskip("zstandard")
    path = tmp_path / "b.mcap"
    originals = _string_bag(path, compression=compression)
    chunks = _summary(path).chunk_indexes
    assert len(chunks) >= 5
    bad = chunks[2]
    lost = _chunk_messages(path, bad)
    assert lost
    # the middle of the compressed records, or the chunk record's own length field
    _flip(path, bad.chunk_start_offset + (bad.chunk_length // 2 if where == "compressed data" else 1))
    info = bag_info(path)                                   # the summary is intact: no damage known yet
    assert not info.damaged and info.message_count == len(originals)
    with pytest.warns(BagDamagedWarning, match=r"skipped 1 corrupt chunk\(s\) .*\(%d messages\)" % len(lost)):
        reading = read_bag(path)
        got = [m.data for m in reading]
    assert got == [d for d in originals if d not in lost]   # everything else, in log-time order
    assert (reading.corrupt_chunks, reading.skipped_messages) == (1, len(lost))


def test_a_corrupt_chunk_in_a_file_without_summary_is_counted_by_the_scanner(tmp_path):
    path = tmp_path / "b.mcap"
    originals = _string_bag(path)
    summary = _summary(path)
    bad = summary.chunk_indexes[1]
    lost = _chunk_messages(path, bad)
    cut = tmp_path / "cut.mcap"                               # a killed recorder: no summary, no footer
    cut.write_bytes(path.read_bytes()[:summary.chunk_indexes[-1].chunk_start_offset])
    _flip(cut, bad.chunk_start_offset + bad.chunk_length // 2)
    info = bag_info(cut)
    assert info.truncated and info.corrupt
    assert f"1 corrupt chunk(s) ({len(lost)} messages)" in info.note
    with pytest.warns(BagTruncatedWarning):
        got = [m.data for m in read_bag(cut)]
    kept = [d for d in originals if d not in lost]
    assert got == kept[:len(got)] and info.message_count == len(got) > 0


def test_a_corrupt_summary_is_noticed_and_the_file_read_front_to_back(tmp_path):
    path = tmp_path / "b.mcap"
    originals = _string_bag(path)
    size = path.stat().st_size
    with open(path, "rb") as fh:
        fh.seek(size - 8 - 20)
        summary_start = int.from_bytes(fh.read(8), "little")
    _flip(path, summary_start + 12, n=40)                     # inside the summary's schema record
    info = bag_info(path)
    assert info.corrupt and not info.truncated and info.message_count == len(originals)
    assert "fails its CRC check" in info.note and "/chatter" in info.topics
    with pytest.warns(BagDamagedWarning, match="read front to back"):
        assert [m.data for m in read_bag(path)] == originals


@pytest.mark.parametrize("text", ["{{{ not yaml", "just a string", "rosbag2_bagfile_information: 5",
                                  "rosbag2_bagfile_information: {relative_file_paths: [7], storage_identifier: mcap}",
                                  "\x00\x01\x02 binary"])
def test_garbage_metadata_yaml_is_one_clear_error_and_repair_ignores_it(tmp_path, text):
    src = tmp_path / "session"
    originals = _string_bag(src)
    (src / "metadata.yaml").write_text(text)
    with pytest.raises(BagMetadataError, match="probemde bag repair"):
        bag_info(src)
    info = recover_bag(src, tmp_path / "fixed")
    assert "ignored its metadata.yaml" in info.note
    assert [m.data for m in read_bag(tmp_path / "fixed")] == originals
    assert yaml.safe_load((tmp_path / "fixed" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["message_count"] == len(originals)
