"""Bag I/O without a ROS runtime: the ros2msg schema text our bags carry, and decoding a type only the bag defines.

The schema text is checked against the installed .msg files, the generated message classes' own field
introspection (no rclpy needed) and rosbags' independent parser. Bags of real rclpy-serialized messages, as
rosbag2, rosbags and the mcap library read them: tests/ros/test_bag_rclpy.py.
"""
import re
import struct
import sys
from pathlib import Path

import pytest
from probemde_core.bag import BagWriter, bag_info, decode_cdr, message_definition, read_bag
from probemde_core.bag.msgdef import DELIMITER
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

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

def test_decode_cdr_of_a_type_only_the_bag_defines(tmp_path):
    definition = "float64 x\nstd_msgs/Header header\n" + DELIMITER + "MSG: std_msgs/Header\n" + \
        _msg_file("std_msgs/Header") + "\n" + DELIMITER + "MSG: builtin_interfaces/Time\n" + \
        _msg_file("builtin_interfaces/Time")
    # CDR by hand: encapsulation header, float64, Time(sec, nanosec), string frame_id 'a'
    data = b"\x00\x01\x00\x00" + struct.pack("<dIII", 1.5, 7, 9, 2) + b"a\x00"
    with BagWriter(tmp_path / "custom.mcap") as w:
        w.add_topic("/custom", "probemde_test/msg/Probe", definition=definition)
        w.add_message("/custom", "probemde_test/msg/Probe", data, T0)
    info = bag_info(tmp_path / "custom.mcap")
    (m,) = read_bag(tmp_path / "custom.mcap")
    msg = decode_cdr(m.type_name, m.data, definition=info.topics["/custom"].definition)
    assert (msg.x, msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (1.5, 7, 9, "a")
