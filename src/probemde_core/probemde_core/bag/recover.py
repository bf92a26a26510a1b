"""Rewrite a bag (typically one cut short by a crash) as a complete, finalised bag."""
from __future__ import annotations

import warnings
from pathlib import Path

from .errors import BagTruncatedWarning
from .reader import BagInfo, bag_info, read_bag
from .writer import BagWriter


def recover_bag(src: str | Path, dst: str | Path, overwrite: bool = False) -> BagInfo:
    """Copy every complete message of ``src`` into a new finalised bag ``dst``; returns the source's info.

    Schemas, QoS profiles and type hashes are carried over from the source, so the copy is what
    the recorder would have written had it closed normally (like ``ros2 bag reindex``).
    """
    info = bag_info(src)
    with BagWriter(dst, overwrite=overwrite) as out:
        for t in info.topics.values():
            out.add_topic(t.name, t.type_name, list(t.qos) or None, definition=t.definition or None,
                          type_hash=t.type_hash)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)   # the caller has info.note
            for m in read_bag(src, info=info):
                out.add_message(m.topic, m.type_name, m.data, m.log_time_ns)
    return info
