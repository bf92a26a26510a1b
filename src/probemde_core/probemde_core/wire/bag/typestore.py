"""rosbags' ROS 2 Jazzy type store, made once: pure-Python CDR (de)serialization and message definitions for
types this Python has no message package for (tf2_msgs)."""
from __future__ import annotations

from functools import lru_cache
from typing import Any

from .bag_errors import BagError


@lru_cache(maxsize=1)
def jazzy_typestore() -> Any:
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise BagError("decoding bags without ROS needs the 'rosbags' package (pip install rosbags)") from None
    return get_typestore(Stores.ROS2_JAZZY)
