"""The message types replay and eval take from a bag. A bag is untrusted data: the type its schema names is looked
up in a fixed list of installed ROS 2 message packages, never used to import a module or define a new type."""
from __future__ import annotations

from ..contract import TOPIC_TYPES
from .bag_errors import BagError
from .msgdef import split_type_name
from .typestore import jazzy_typestore

#: ROS 2 Jazzy's common_interfaces, the core interface packages they build on, tf2_msgs (/tf) and rosgraph_msgs
#: (/clock), and the package of every contract topic type
ALLOWED_PACKAGES: frozenset[str] = frozenset({
    "actionlib_msgs", "builtin_interfaces", "diagnostic_msgs", "geometry_msgs", "nav_msgs", "rosgraph_msgs",
    "sensor_msgs", "shape_msgs", "std_msgs", "stereo_msgs", "tf2_msgs", "trajectory_msgs", "unique_identifier_msgs",
    "visualization_msgs", *(t.split("/")[0] for t in TOPIC_TYPES.values())})

#: longest bag-given text a warning shows
_SHOWN_CHARS = 80


def allowed_type(type_name: str) -> str | None:
    """The rosbag2 spelling ('pkg/msg/Type') of a message type of an allowed package that rosbags' stock Jazzy
    store defines, else None: only such types are decoded or published."""
    try:
        pkg, ns, name = split_type_name(type_name)
    except BagError:
        return None
    full = f"{pkg}/{ns}/{name}"
    if ns != "msg" or pkg not in ALLOWED_PACKAGES or full not in jazzy_typestore().fielddefs:
        return None
    return full


def shown(text: str) -> str:
    """Bag-given text fit for one line of output: quoted and escaped, and cut short when long."""
    return repr(text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS] + "...")


def refused_note(topic: str, type_name: str) -> str:
    """The warning for a topic skipped because its type is not allowed."""
    return (f"skipped topic {shown(topic)}: its message type {shown(type_name)} is not one of the allowed ROS 2 "
            "message packages (a bag's types are never imported)")
