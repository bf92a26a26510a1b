"""Decode CDR message bytes into Python objects without a ROS runtime (rosbags' pure-Python typestore)."""
from __future__ import annotations

from typing import Any

from .allowlist import allowed_type, shown
from .bag_errors import BagError
from .typestore import jazzy_typestore


def decode_cdr(type_name: str, data: bytes) -> Any:
    """Deserialize one CDR message of ``type_name``, a type of the allowlist (``allowed_type``).

    Returns rosbags' dataclass for the type: same field names as the rclpy message, arrays of
    numbers as numpy arrays. A type only a bag defines is refused: its definition is never turned into code.
    """
    name = allowed_type(type_name)
    if name is None:
        raise BagError(f"message type {shown(type_name)} is not one of the allowed ROS 2 message packages")
    try:
        return jazzy_typestore().deserialize_cdr(bytes(data), name)
    except Exception as exc:
        raise BagError(f"cannot decode a {name} message ({len(data)} bytes): {exc}") from None
