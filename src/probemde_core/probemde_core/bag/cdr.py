"""Decode CDR message bytes into Python objects without a ROS runtime (rosbags' pure-Python typestore)."""
from __future__ import annotations

from typing import Any

from .errors import BagError
from .msgdef import normalize_type_name
from .typestore import jazzy_typestore


def decode_cdr(type_name: str, data: bytes, definition: str | None = None) -> Any:
    """Deserialize one CDR message of ``type_name``; ``definition`` (a bag's ros2msg schema) adds unknown types.

    Returns rosbags' dataclass for the type: same field names as the rclpy message, arrays of
    numbers as numpy arrays.
    """
    store = jazzy_typestore()
    name = normalize_type_name(type_name)
    if name not in store.fielddefs:
        if not definition:
            raise BagError(f"unknown message type '{name}': not a ROS 2 Jazzy type "
                           "and the bag has no definition for it")
        from rosbags.typesys import get_types_from_msg
        try:
            store.register(get_types_from_msg(definition, name))
        except Exception as exc:   # rosbags raises several parser/typesys errors
            raise BagError(f"cannot use the bag's definition of '{name}': {exc}") from None
    try:
        return store.deserialize_cdr(bytes(data), name)
    except Exception as exc:
        raise BagError(f"cannot decode a {name} message ({len(data)} bytes): {exc}") from None
