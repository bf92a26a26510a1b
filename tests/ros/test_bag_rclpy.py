"""Bag I/O: our MCAP bags as rosbag2, rosbags (independent reader) and the mcap library see them, and what a
recorder killed with SIGKILL leaves (the one test here over real DDS).

Messages are real rclpy messages serialized by rclpy; reading back uses rosbags' own
typestore built from our schema text and its stock ROS 2 Jazzy store, and the mcap reader. The schema text
and decoding a type only the bag defines need no rclpy: tests/core/test_bag.py.
"""
import os
import random
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer as McapWriter
from probemde_core.wire.bag import (
    BagError,
    BagTruncatedWarning,
    BagWriter,
    QosProfile,
    bag_info,
    decode_cdr,
    message_definition,
    qos_from_yaml,
    qos_to_yaml,
    read_bag,
    recover_bag,
)
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Float64, String
from visualization_msgs.msg import Marker, MarkerArray

JAZZY = get_typestore(Stores.ROS2_JAZZY)
SHARE = Path(sys.prefix) / "share"
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
T0 = 1_700_000_000_000_000_000


# -- real messages of every session type --------------------------------------------------------

def _stamp(i):
    return Time(sec=1_700_000_000 + i, nanosec=1000 * i)


def session_messages(n=4, seed=0):
    """[(topic, type_name, rclpy message)] with every type a ProbeMDE session records."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        h = (_stamp(i), "camera_optical")
        img = Image(height=6, width=8, encoding="rgb8", step=24)
        img.header.stamp, img.header.frame_id = h
        img.data = rng.integers(0, 256, 6 * 24, dtype=np.uint8).tobytes()
        depth = Image(height=6, width=8, encoding="32FC1", step=32, is_bigendian=0)
        depth.header.stamp, depth.header.frame_id = h
        d = rng.uniform(0.003, 0.12, (6, 8)).astype(np.float32)
        d[0, 0] = np.nan
        depth.data = d.tobytes()
        info = CameraInfo(height=6, width=8, distortion_model="plumb_bob")
        info.header.stamp, info.header.frame_id = h
        info.k = [7.0, 0.0, 4.0, 0.0, 7.0, 3.0, 0.0, 0.0, 1.0]
        info.d = [0.0] * 5
        info.p = [7.0, 0.0, 4.0, 0.0, 0.0, 7.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        fields = [PointField(name=c, offset=4 * k, datatype=PointField.FLOAT32, count=1)
                  for k, c in enumerate("uvxyz")]
        pts = rng.normal(size=(3, 5)).astype(np.float32)
        cloud = PointCloud2(height=1, width=3, fields=fields, is_bigendian=False, point_step=20, row_step=60,
                            is_dense=True)
        cloud.header.stamp, cloud.header.frame_id = h
        cloud.data = pts.tobytes()
        js = JointState(name=["tube1_rot", "tube1_tr"], position=[0.1 * i, 0.002], velocity=[], effort=[])
        js.header.stamp = _stamp(i)
        status = DiagnosticArray(status=[DiagnosticStatus(
            level=DiagnosticStatus.OK, name="probemde/session", message="probing", hardware_id="sim",
            values=[KeyValue(key="iteration", value=str(i)), KeyValue(key="u_total", value="1.5e-06")])])
        status.header.stamp = _stamp(i)
        marker = Marker(ns="probes", id=i, type=Marker.SPHERE_LIST, action=Marker.ADD,
                        points=[Point(x=0.001 * i, y=0.0, z=0.05)], colors=[ColorRGBA(r=1.0, a=1.0)],
                        lifetime=Duration(sec=1))
        marker.header.stamp, marker.header.frame_id = h
        marker.scale.x = marker.scale.y = marker.scale.z = 0.001
        out += [("/camera/image_raw", "sensor_msgs/msg/Image", img),
                ("/probemde/depth", "sensor_msgs/msg/Image", depth),
                ("/probemde/camera_info", "sensor_msgs/msg/CameraInfo", info),
                ("/probemde/measurements", "sensor_msgs/msg/PointCloud2", cloud),
                ("/arm/joint_states", "sensor_msgs/msg/JointState", js),
                ("/arm/capacitance", "std_msgs/msg/Float64", Float64(data=0.25 + i)),
                ("/probemde/status", "diagnostic_msgs/msg/DiagnosticArray", status),
                ("/probemde/markers", "visualization_msgs/msg/MarkerArray", MarkerArray(markers=[marker])),
                ("/sim/scene_description", "std_msgs/msg/String", String(data=f'{{"seed": {i}}}'))]
    return out


def write_session_bag(path, msgs, **kw):
    """Write msgs at 1 ms spacing; the status topic offers latched QoS (an rclpy profile)."""
    with BagWriter(path, **kw) as w:
        for k, (topic, type_name, msg) in enumerate(msgs):
            qos = LATCHED if topic == "/probemde/status" else None
            w.add_message(topic, type_name, serialize_message(msg), T0 + k * 1_000_000,
                          T0 + k * 1_000_000 - 500, qos=qos)
    return path


def assert_same_message(ros, other, where="msg"):
    """Field-by-field equality of an rclpy message and a rosbags-decoded one."""
    for name, ftype in ros.get_fields_and_field_types().items():
        a, b = getattr(ros, name), getattr(other, name)
        if ftype == "octet":                   # ROS 'byte': rclpy gives b'\x05', rosbags 5
            assert a[0] == b, f"{where}.{name}"
        elif hasattr(a, "get_fields_and_field_types"):
            assert_same_message(a, b, f"{where}.{name}")
        elif isinstance(a, (list, tuple)) and a and hasattr(a[0], "get_fields_and_field_types"):
            assert len(a) == len(b), f"{where}.{name}"
            for k, (x, y) in enumerate(zip(a, b)):
                assert_same_message(x, y, f"{where}.{name}[{k}]")
        elif isinstance(a, str):
            assert a == b, f"{where}.{name}"
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f"{where}.{name}")


def assert_stored_bytes(raw, msg, type_name):
    """The bag holds rclpy's serialization cut to the message's exact CDR length (as DDS sends it).

    serialize_message (rmw_fastrtps) returns Fast-CDR's size estimate, ending in junk bytes for
    e.g. JointState, and leaves alignment padding uninitialised, so bytes are compared through
    rclpy's own deserializer; the exact length comes from rosbags' serializer, independent of ours.
    """
    assert deserialize_message(raw, type(msg)) == msg
    assert len(raw) == len(JAZZY.serialize_cdr(JAZZY.deserialize_cdr(raw, type_name), type_name))


@pytest.fixture(scope="module")
def published():
    return session_messages()


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory, published):
    return write_session_bag(tmp_path_factory.mktemp("bags") / "session", published)


@pytest.fixture(scope="module")
def bag_file(tmp_path_factory, published):
    return write_session_bag(tmp_path_factory.mktemp("bags") / "session.mcap", published)


# -- layout and independent readers -------------------------------------------------------------

def test_directory_layout_is_rosbag2s(bag_dir, published):
    assert sorted(p.name for p in bag_dir.iterdir()) == ["metadata.yaml", "session_0.mcap"]
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["session_0.mcap"]
    assert meta["message_count"] == len(published)
    assert meta["duration"]["nanoseconds"] == (len(published) - 1) * 1_000_000
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == {t: sum(1 for m in published if m[0] == t) for t, _, _ in published}


@pytest.mark.parametrize("which", ["bag_dir", "bag_file"])
def test_rosbags_decodes_every_message_equal_to_what_was_published(which, request, published):
    path = request.getfixturevalue(which)
    with AnyReader([path]) as reader:      # typestore built from our ros2msg schemas; checks type hashes
        got = [(c.topic, c.msgtype, reader.deserialize(raw, c.msgtype), raw, t)
               for c, t, raw in reader.messages()]
    assert len(got) == len(published)
    for k, ((topic, type_name, msg), (gtopic, gtype, decoded, raw, t)) in enumerate(zip(published, got)):
        assert (gtopic, gtype, t) == (topic, type_name, T0 + k * 1_000_000)
        assert_stored_bytes(raw, msg, type_name)
        assert_same_message(msg, decoded, topic)
        assert_same_message(msg, JAZZY.deserialize_cdr(raw, type_name), topic)   # rosbags' stock Jazzy types


def test_rosbags_directory_reader_sees_metadata_and_qos(bag_dir, published):
    with RosbagsReader(bag_dir) as reader:
        assert reader.message_count == len(published)
        assert reader.start_time == T0
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == {m[0] for m in published}
        status = conns["/probemde/status"].ext.offered_qos_profiles
        assert len(status) == 1
        assert status[0].history == QosHistory.KEEP_LAST and status[0].depth == 1
        assert status[0].reliability == QosReliability.RELIABLE
        assert status[0].durability == QosDurability.TRANSIENT_LOCAL
        assert status[0].deadline.sec == 9223372036 and status[0].deadline.nsec == 854775807
        depth = conns["/probemde/depth"].ext.offered_qos_profiles[0]
        assert depth.durability == QosDurability.VOLATILE and depth.depth == 10
        # messages() matches metadata.yaml connections to MCAP channels by QoS too: all must come through
        assert sum(1 for _ in reader.messages()) == len(published)


def test_mcap_reader_sees_chunked_indexed_compressed_ros2_bag(bag_file, published):
    with open(bag_file, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        types = {m[1] for m in published}
        assert sorted(s.name for s in summary.schemas.values()) == sorted(types)    # one schema per type
        assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        st = summary.statistics
        assert st.message_count == len(published) and st.schema_count == len(types)
        assert st.message_start_time == T0 and st.message_end_time == T0 + (len(published) - 1) * 1_000_000
        assert summary.chunk_indexes and all(c.compression == "lz4" for c in summary.chunk_indexes)
        assert all(c.message_index_offsets for c in summary.chunk_indexes)
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert qos_from_yaml(by_topic["/probemde/status"].metadata["offered_qos_profiles"]) == \
            [QosProfile.from_rclpy(LATCHED)]
        got = list(reader.iter_messages(log_time_order=True))
        assert len(got) == len(published)
        for k, ((topic, _, msg), (_, channel, m)) in enumerate(zip(published, got)):
            assert channel.topic == topic
            assert_stored_bytes(m.data, msg, channel_type(summary, channel))
            assert (m.log_time, m.publish_time) == (T0 + k * 1_000_000, T0 + k * 1_000_000 - 500)
        records = [md for md in reader.iter_metadata() if md.name == "rosbag2"]
        final = yaml.safe_load(records[-1].metadata["serialized_metadata"])
        assert final["version"] == 9 and final["message_count"] == len(published)


def channel_type(summary, channel):
    return summary.schemas[channel.schema_id].name


def test_type_hashes_match_an_independent_computation(bag_file):
    info = bag_info(bag_file)
    for topic in info.topics.values():
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(topic.definition, topic.type_name))
        assert topic.type_hash == store.hash_rihs01(topic.type_name), topic.name
        assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", topic.type_hash)


# -- QoS ------------------------------------------------------------------------------------------

def test_qos_yaml_is_rosbag2_jazzy_form_and_round_trips():
    text = qos_to_yaml([QosProfile.from_rclpy(LATCHED)])
    item = yaml.safe_load(text)[0]
    assert list(item) == ["history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
                          "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
    assert (item["history"], item["depth"], item["reliability"], item["durability"], item["liveliness"]) == \
        ("keep_last", 1, "reliable", "transient_local", "automatic")
    assert item["lifespan"] == {"sec": 9223372036, "nsec": 854775807}
    assert qos_from_yaml(text) == [QosProfile.from_rclpy(LATCHED)]
    # older bags (metadata < 9) store the rmw integers; ours must read them too
    old = "- history: 3\n  depth: 0\n  reliability: 2\n  durability: 2\n  deadline: {sec: 0, nsec: 0}\n" \
          "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n" \
          "  avoid_ros_namespace_conventions: false"
    (q,) = qos_from_yaml(old)
    assert (q.history, q.reliability, q.durability, q.deadline_ns) == ("unknown", "best_effort", "volatile", None)
    with pytest.raises(BagError, match="reliability"):
        QosProfile(reliability="sometimes")


# -- reading with our own API ---------------------------------------------------------------------

def test_bag_info_and_read_bag(bag_dir, published):
    info = bag_info(bag_dir)
    assert info.profile == "ros2" and not info.truncated and info.ros_distro == "jazzy"
    assert info.message_count == len(published) and info.start_ns == T0
    assert info.duration_ns == (len(published) - 1) * 1_000_000
    assert info.types["/probemde/markers"] == "visualization_msgs/msg/MarkerArray"
    assert info.topics["/probemde/status"].qos == (QosProfile.from_rclpy(LATCHED),)
    depth = [m for m in published if m[0] == "/probemde/depth"]
    got = list(read_bag(bag_dir, topics=["/probemde/depth"]))
    assert [deserialize_message(g.data, Image) for g in got] == [m[2] for m in depth]
    topic, type_name, _data, t = got[0]                       # a plain 4-tuple too
    assert (topic, type_name) == ("/probemde/depth", "sensor_msgs/msg/Image") and t > T0
    for (_, type_name, msg), m in zip(published, read_bag(bag_dir)):
        assert_same_message(msg, decode_cdr(type_name, m.data), type_name)    # no ROS runtime needed


def test_writer_cuts_serialize_message_junk_to_the_exact_cdr_length(tmp_path):
    from std_msgs.msg import Empty
    msgs = [("/arm/joint_states", "sensor_msgs/msg/JointState", JointState(name=["a", "bb"], position=[0.1, 0.2])),
            ("/empty", "std_msgs/msg/Empty", Empty()),
            ("/arm/joint_states", "sensor_msgs/msg/JointState", JointState())]
    with BagWriter(tmp_path / "junk.mcap") as w:
        for k, (topic, type_name, msg) in enumerate(msgs):
            w.add_message(topic, type_name, serialize_message(msg), T0 + k)
    stored = list(read_bag(tmp_path / "junk.mcap"))
    for (topic, type_name, msg), m in zip(msgs, stored):
        assert_stored_bytes(m.data, msg, type_name)
        assert deserialize_message(m.data, type(msg)) == msg          # rclpy reads the cut bytes back
    assert len(stored[1].data) == 5                                 # Empty goes on the wire as one uint8
    assert len(stored[0].data) < len(serialize_message(msgs[0][2]))


# ROS strings are C strings in UTF-8: no NUL, and no lone surrogates (they cannot be encoded)
ROS_TEXT = st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=9)


@settings(max_examples=40, deadline=None)
@given(names=st.lists(ROS_TEXT, max_size=4), values=st.lists(st.floats(allow_nan=False), max_size=5),
       points=st.integers(0, 5), colors=st.integers(0, 3), text=ROS_TEXT, level=st.integers(0, 3))
def test_cdr_length_is_exact_for_varied_messages(names, values, points, colors, text, level):
    from probemde_core.wire.bag.cdrsize import cdr_length, parse_definition
    marker = Marker(ns=text, points=[Point(x=float(k)) for k in range(points)],
                    colors=[ColorRGBA(g=0.5)] * colors, text=text)
    msgs = [("sensor_msgs/msg/JointState", JointState(name=names, position=values, effort=values[:1])),
            ("visualization_msgs/msg/MarkerArray", MarkerArray(markers=[marker] * (points % 3))),
            ("diagnostic_msgs/msg/DiagnosticArray", DiagnosticArray(status=[DiagnosticStatus(
                level=bytes([level]), name=text, values=[KeyValue(key=n, value=text) for n in names])])),
            ("std_msgs/msg/String", String(data=text))]
    for type_name, msg in msgs:
        raw = serialize_message(msg)
        n = cdr_length(parse_definition(message_definition(type_name), type_name), type_name, raw)
        assert_stored_bytes(raw[:n], msg, type_name)


# -- finalising -------------------------------------------------------------------------------------

def test_close_twice_and_finalised_on_keyboard_interrupt(tmp_path):
    path = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        with BagWriter(path) as w:
            for k in range(3):
                w.add_message("/arm/capacitance", "std_msgs/msg/Float64", serialize_message(Float64(data=k)), T0 + k)
            raise KeyboardInterrupt
    assert w.closed
    w.close()                                                    # second close is a no-op
    with pytest.raises(BagError, match="closed"):
        w.add_message("/arm/capacitance", "std_msgs/msg/Float64", serialize_message(Float64()), T0)
    info = bag_info(path)
    assert not info.truncated and info.message_count == 3
    with open(path / "interrupted_0.mcap", "rb") as fh:          # summary present: finalised
        assert make_reader(fh).get_summary().statistics.message_count == 3


# -- recovery of a bag cut short --------------------------------------------------------------------

def _chunk_message_counts(path):
    """(chunk end offset, messages in it) for each chunk of an intact bag, from its own index."""
    out = []
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
        for ci in summary.chunk_indexes:
            fh.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(fh))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


def test_truncated_copy_yields_every_complete_message(tmp_path):
    msgs = session_messages(n=12, seed=3)
    full = write_session_bag(tmp_path / "full.mcap", msgs, chunk_size=2048)
    data = full.read_bytes()
    originals = [m.data for m in read_bag(full)]
    assert len(originals) == len(msgs)
    chunks = _chunk_message_counts(full)
    assert len(chunks) > 5
    rng = np.random.default_rng(1)
    cuts = sorted(set(rng.integers(300, len(data) - 1, 12).tolist()) | {chunks[2][0], chunks[-1][0] + 3, len(data) - 9})
    for cut in cuts:
        part = tmp_path / f"cut_{cut}.mcap"
        part.write_bytes(data[:cut])
        with pytest.warns(BagTruncatedWarning, match="bag truncated") as record:
            got = list(read_bag(part))
        note = str(record[0].message)
        complete_before = sum(n for end, n in chunks if end <= cut)
        assert len(got) >= complete_before, cut                       # nothing complete is lost
        assert [g.data for g in got] == originals[:len(got)], cut      # and what comes back is exact
        assert f"recovered {len(got)} complete" in note or f"recovered all {len(got)} messages" in note
        if got:
            assert "t=" in note
        info = bag_info(part)
        assert info.truncated and info.message_count == len(got) and info.note == note
    # a crash-cut bag can be rewritten as a complete one that rosbags reads
    part = tmp_path / "cut_mid.mcap"
    part.write_bytes(data[: len(data) // 2])
    fixed = tmp_path / "fixed"
    info = recover_bag(part, fixed)
    with AnyReader([fixed]) as reader:
        raws = [raw for _, _, raw in reader.messages()]
    assert raws == originals[: info.message_count] and info.message_count > 0
    assert not bag_info(fixed).truncated


def test_messages_of_a_cut_chunk_are_recovered(tmp_path):
    """One big lz4 chunk cut in half still gives the messages of its complete lz4 blocks."""
    rng = np.random.default_rng(0)
    path = tmp_path / "one_chunk.mcap"
    images = []
    with BagWriter(path, flush_interval_s=float("inf")) as w:
        for k in range(12):
            img = Image(height=64, width=64, encoding="rgb8", step=192)
            img.data = rng.integers(0, 256, 64 * 64 * 3, dtype=np.uint8).tobytes()
            images.append(serialize_message(img))
            w.add_message("/camera/image_raw", "sensor_msgs/msg/Image", images[-1], T0 + k)
    assert len(_chunk_message_counts(path)) == 1
    part = tmp_path / "half.mcap"
    part.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.warns(BagTruncatedWarning, match="recovered from it"):
        got = [m.data for m in read_bag(part)]
    assert 0 < len(got) < 12 and got == images[: len(got)]


# -- a recorder killed with SIGKILL, over real DDS -----------------------------------------------------

#: rounds of the SIGKILL test (PROBEMDE_KILL_ROUNDS=10 measures the loss over ten kills)
KILL_ROUNDS = int(os.environ.get("PROBEMDE_KILL_ROUNDS", "1"))
KILL_RATE_HZ = 50


@pytest.mark.parametrize("round_", range(KILL_ROUNDS))
@pytest.mark.parametrize("paused", [False, True], ids=["streaming", "after a pause"])
def test_a_recorder_killed_with_sigkill_loses_at_most_a_second_and_repair_recovers_the_rest(tmp_path, paused,
                                                                                           round_):
    """The recorder process records a known stream (Float64 k, 50 Hz) until it says it holds 100 messages; it is
    SIGKILLed a random part of a second later, still streaming, or 1.2 s after the stream stopped: `probemde bag
    repair` gives back every message in order, all up to 1 s before the kill (the last before a pause too, with no
    later message to push them out)."""
    from probemde_nodes.cli import main
    from probemde_nodes.node_util import topic_qos
    from rosgraph import Graph, isolate_domain, start_node, stop

    isolate_domain()
    topic, bag = "/arm/capacitance", tmp_path / "bag"
    recorder = start_node("session_recorder", tmp_path, f"bag:={bag}", f"topics:=[{topic}]")
    graph = Graph()
    sent, held = [], []           # publish times (message k carries k); the counts the recorder reports
    stop_at = [float("inf")]
    try:
        node = graph.node("sigkill_test")
        pub = node.create_publisher(Float64, topic, topic_qos(topic))

        def publish():
            if pub.get_subscription_count() and time.monotonic() < stop_at[0]:   # once the recorder listens
                pub.publish(Float64(data=float(len(sent))))
                sent.append(time.monotonic())

        node.create_timer(1.0 / KILL_RATE_HZ, publish)
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: held.extend(
            int(st.message.split()[0]) for st in m.status if st.name == "probemde/session_recorder"),
            topic_qos("/diagnostics"))
        assert graph.wait_for(lambda: bool(held) and held[-1] >= 2 * KILL_RATE_HZ, 60, (recorder,)), \
            (tmp_path / "session_recorder.log").read_text()
        now = time.monotonic()
        if paused:
            stop_at[0], kill_at = now, now + 1.2
        else:                      # at a random phase of the recorder's flushes
            kill_at = now + random.Random(round_).uniform(0.0, 1.0)
        graph.wait_for(lambda: time.monotonic() >= kill_at, 10, (recorder,))
        killed = time.monotonic()
        os.kill(recorder.pid, signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        stop(recorder)
        graph.close()
    assert not (bag / "metadata.yaml").exists()                   # it never closed the bag
    assert main(["bag", "repair", str(bag), "--out", str(tmp_path / "fixed")]) == 0
    got = [int(decode_cdr(m.type_name, m.data).data) for m in read_bag(tmp_path / "fixed")]
    # in order without a gap; the first few may go while the recorder's side of discovery completes
    assert got and got == list(range(got[0], got[-1] + 1)) and got[0] < KILL_RATE_HZ, got
    assert len(got) >= held[-1] - KILL_RATE_HZ, (len(got), held)
    lost_s = killed - sent[got[-1] + 1] if got[-1] + 1 < len(sent) else 0.0     # from the first message missing
    print(f"SIGKILL of the recorder {killed - sent[-1]:.3f} s after the last of {len(sent)} messages at "
          f"{KILL_RATE_HZ} Hz: messages {got[0]}-{got[-1]} recovered, those of the last {lost_s:.3f} s before the "
          "kill lost")
    assert lost_s <= 1.0, f"{len(sent) - len(got)} messages of the last {lost_s:.3f} s before the kill lost"


# -- bad input -----------------------------------------------------------------------------------

def test_bad_inputs_raise_one_clear_error(tmp_path, bag_file):
    notbag = tmp_path / "notes.txt"
    notbag.write_text("hello, not an mcap file\n")
    with pytest.raises(BagError, match="not an MCAP file"):
        bag_info(notbag)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        bag_info(empty)
    with pytest.raises(BagError, match="does not exist"):
        read_bag(tmp_path / "missing")
    (tmp_path / "dir").mkdir()
    with pytest.raises(BagError, match="without .mcap files"):
        bag_info(tmp_path / "dir")
    other = tmp_path / "json.mcap"                               # an MCAP file of another profile
    with open(other, "wb") as fh:
        w = McapWriter(fh)
        w.start(profile="", library="test")
        sid = w.register_schema("Pose", "jsonschema", b"{}")
        cid = w.register_channel("/pose", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(BagError, match="profile '\\(none\\)', not a ROS 2 bag"):
        read_bag(other)
    with pytest.raises(BagError, match="has no topic /probemde/variance"):
        read_bag(bag_file, topics=["/probemde/depth", "/probemde/variance"])
    with pytest.raises(BagError, match="message type 'probemde_test/msg/Nothing' is not one of the allowed"):
        decode_cdr("probemde_test/msg/Nothing", b"\x00\x01\x00\x00")
    with pytest.raises(BagError, match="cannot decode"):
        decode_cdr("sensor_msgs/msg/Image", b"\x00\x01\x00\x00\x01")
    with BagWriter(tmp_path / "w.mcap") as w:
        with pytest.raises(BagError, match="unknown message type 'no_such_msgs/msg/Thing'"):
            w.add_message("/x", "no_such_msgs/msg/Thing", b"\x00\x01\x00\x00", T0)
        with pytest.raises(BagError, match="not a ROS message type name"):
            w.add_message("/x", "Image", b"\x00\x01\x00\x00", T0)
        with pytest.raises(BagError, match="serialized CDR bytes"):
            w.add_message("/x", "std_msgs/msg/String", String(data="a"), T0)
        w.add_message("/x", "std_msgs/msg/String", serialize_message(String(data="a")), T0)
        with pytest.raises(BagError, match="not a valid sensor_msgs/msg/Image"):
            w.add_message("/img", "sensor_msgs/msg/Image", serialize_message(String(data="a")), T0)
        with pytest.raises(BagError, match="recorded as std_msgs/msg/String"):
            w.add_message("/x", "std_msgs/msg/Float64", serialize_message(Float64()), T0)
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "w.mcap")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "other.txt").write_text("x")
    with pytest.raises(BagError, match="not empty"):
        BagWriter(tmp_path / "full")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: mcap\n"
                                          "  relative_file_paths: [broken_0.mcap]\n")
    with pytest.raises(BagError, match="incomplete: missing"):
        bag_info(broken)
