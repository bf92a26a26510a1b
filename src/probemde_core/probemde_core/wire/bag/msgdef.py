"""ROS 2 message definitions in rosbag2's ``ros2msg`` schema form, built from installed ``.msg`` files.

rosbag2 (``rosbag2_cpp::LocalMessageDefinitionSource``) stores for each type its ``.msg`` text,
then for every dependency, depth first in sorted order and each only once, a line of 80 ``=``, a
line ``MSG: pkg/Type`` and that type's ``.msg`` text; the top-level type has no ``MSG:`` line.
We reproduce that text byte for byte so ROS tools, Foxglove and rosbags decode our bags.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from .bag_errors import BagError
from .typestore import jazzy_typestore

#: rosbag2's delimiter between definitions (a line of 80 '=').
DELIMITER = "=" * 80 + "\n"

# rosbag2's pattern for field types in a .msg file ("foo_msgs/Bar" in "foo_msgs/Bar[] bar").
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
# rosbag2's list plus wstring (a builtin it does not list; none of our types use it).
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """'sensor_msgs/msg/Image' or 'sensor_msgs/Image' -> ('sensor_msgs', 'msg', 'Image')."""
    m = _TYPE_NAME.match(type_name or "")
    if not m:
        raise BagError(f"'{type_name}' is not a ROS message type name like 'sensor_msgs/msg/Image'")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type_name(type_name: str) -> str:
    """The rosbag2 spelling of a type: 'sensor_msgs/Image' -> 'sensor_msgs/msg/Image'."""
    return "/".join(split_type_name(type_name))


def share_roots() -> tuple[Path, ...]:
    """Where installed ROS packages keep ``share/<pkg>``: AMENT_PREFIX_PATH entries, then this Python's prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[Path] = []
    for p in prefixes:
        share = Path(p) / "share"
        if share not in seen:
            seen.append(share)
    return tuple(seen)


def _interface_file(type_name: str, suffix: str, roots: tuple[Path, ...]) -> Path | None:
    pkg, ns, name = split_type_name(type_name)
    for root in roots:
        path = root / pkg / ns / (name + suffix)
        if path.is_file():
            return path
    return None


@lru_cache(maxsize=256)
def _msg_text(type_name: str, roots: tuple[Path, ...]) -> str:
    path = _interface_file(type_name, ".msg", roots)
    if path is None:
        pkg = split_type_name(type_name)[0]
        where = ", ".join(str(r) for r in roots)
        raise BagError(f"unknown message type '{type_name}': no {pkg} .msg file under {where} "
                       "(is the package installed, or AMENT_PREFIX_PATH set?)")
    return path.read_bytes().decode("utf-8")


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of one .msg text as 'pkg/Type', sorted (rosbag2's std::set order)."""
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        typ = m.group(1)
        if typ in _PRIMITIVES:
            continue
        deps.add(typ if "/" in typ else f"{package}/{typ}")
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of a type (its .msg text plus every dependency) as rosbag2 writes it;
    a type with no installed .msg (tf2_msgs has no wheel) comes from rosbags' Jazzy type store, without comments."""
    try:
        return _installed_definition(type_name)
    except BagError:
        store, name = jazzy_typestore(), normalize_type_name(type_name)
        if name not in store.fielddefs:
            raise
        return store.generate_msgdef(name, ros_version=2)[0]


def _installed_definition(type_name: str) -> str:
    roots = share_roots()
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message definition of '{type_name}' nests too deeply (a cycle?)")
        text = _msg_text(name, roots)
        out = text
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


def definition_types(definition: str, type_name: str) -> list[str]:
    """Names in a ``ros2msg`` text: the top-level type, then each ``MSG:`` header in order."""
    names = [normalize_type_name(type_name)]
    for block in definition.split("\n" + DELIMITER)[1:]:
        header = block.split("\n", 1)[0]
        if not header.startswith("MSG: "):
            raise BagError(f"malformed message definition of '{type_name}': expected 'MSG: ' after the delimiter")
        names.append(normalize_type_name(header[5:].strip()))
    return names


@lru_cache(maxsize=256)
def _type_hash(type_name: str, roots: tuple[Path, ...]) -> str:
    path = _interface_file(type_name, ".json", roots)
    if path is None:
        return ""
    try:
        hashes = json.loads(path.read_text(encoding="utf-8")).get("type_hashes", [])
    except (OSError, ValueError):
        return ""
    full = normalize_type_name(type_name)
    return next((h.get("hash_string", "") for h in hashes if h.get("type_name") == full), "")


def type_description_hash(type_name: str) -> str:
    """The RIHS01 type hash the installed package ships (``share/<pkg>/msg/<Type>.json``), or '' if none."""
    return _type_hash(normalize_type_name(type_name), share_roots())
