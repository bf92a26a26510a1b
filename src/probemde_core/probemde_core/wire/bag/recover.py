"""Rewrite a bag (typically one cut short by a crash, or damaged) as a complete, finalised bag."""
from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

from .bag_errors import BagDamagedWarning, BagError, BagMetadataError
from .reader import BagInfo, bag_info, read_bag
from .writer import BagWriter


def _source_info(src: str | Path) -> tuple[BagInfo, str]:
    """The source's info, and a note if its metadata.yaml had to be ignored (unreadable, or naming missing files)."""
    try:
        return bag_info(src), ""
    except BagMetadataError as exc:
        return bag_info(src, use_metadata=False), f"ignored its metadata.yaml: {exc.problem}"


def _declare_topics(out: BagWriter, info: BagInfo) -> tuple[list[str], str]:
    """Declare the source's topics in ``out``: (topics kept, note naming those that cannot be carried over)."""
    kept, lost = [], []
    for t in info.topics.values():
        if not t.type_name or t.message_encoding != "cdr":
            lost.append(t.name)             # its schema was lost with a damaged chunk, or it is not ROS 2 data
            continue
        try:
            out.add_topic(t.name, t.type_name, list(t.qos) or None, definition=t.definition or None,
                          type_hash=t.type_hash)
        except BagError:                    # e.g. no definition in the bag and none installed
            lost.append(t.name)
            continue
        kept.append(t.name)
    note = f"left out topic(s) without a usable type: {', '.join(lost)}" if lost else ""
    return kept, note


def _join(*notes: str) -> str:
    """The non-empty notes as one, ' | '-separated (how BagInfo.note joins its files' notes)."""
    return " | ".join(n for n in notes if n)


def check_destination(src: str | Path, dst: str | Path) -> None:
    """BagError unless ``dst`` is a new path outside ``src``: a repair never writes into or over its source, over
    an existing file or directory (an empty one too), or through a symbolic link (a dangling one too)."""
    s, d = Path(src), Path(dst)
    if d.is_symlink():
        state = "dangling " if not d.exists() else ""
        raise BagError(f"destination '{d}' is a {state}symbolic link (to '{os.readlink(d)}'); "
                       "a repaired bag is written only to a new path")
    source, target = s.resolve(), d.resolve()
    if target == source:
        raise BagError(f"destination '{d}' is the bag being repaired; choose a new path")
    if source in target.parents:
        raise BagError(f"destination '{d}' is inside the bag being repaired ('{s}'); choose a path outside it")
    if d.exists():
        kind = "a file" if not d.is_dir() else "an empty directory" if not any(d.iterdir()) else "a directory"
        raise BagError(f"destination '{d}' already exists ({kind}); choose a new path")


def recover_bag(src: str | Path, dst: str | Path) -> BagInfo:
    """Copy every readable message of ``src`` into a new finalised bag ``dst``; returns the source's info.

    Schemas, QoS profiles and type hashes are carried over from the source, so the copy is what
    the recorder would have written had it closed normally (like ``ros2 bag reindex``). The info's
    ``note`` says everything that was lost: the truncation or damage ``bag_info`` found, corrupt
    chunks met while reading, messages too short for their type (dropped), topics without a usable
    type (left out), an ignored metadata.yaml.
    BagError if ``dst`` is not a new path outside ``src`` (``check_destination``), or if ``src`` holds no readable
    message: ``dst`` is then not created, or (when that was found out only while copying) left for the caller to
    remove.
    """
    check_destination(src, dst)
    info, metadata_note = _source_info(src)
    if info.message_count == 0:
        raise BagError(f"bag '{src}' holds no complete message: nothing to recover"
                       + (f" ({info.note})" if info.note else ""))
    dropped = 0
    with BagWriter(dst, flush_interval_s=math.inf) as out:     # finalised at the end: chunks by size alone
        kept, topics_note = _declare_topics(out, info)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagDamagedWarning)    # the caller gets the returned info's note
            reading = read_bag(src, kept, info=info)
            for m in reading:
                try:
                    out.add_message(m.topic, m.type_name, m.data, m.log_time_ns)
                except BagError:     # bytes that do not fit the message's type: not worth keeping
                    dropped += 1
        lost = f"dropped {dropped} message(s) whose bytes do not fit their type" if dropped else ""
        if out.message_count == 0:
            raise BagError(f"nothing to recover from bag '{src}': no message could be read ("
                           + _join(info.note, reading.note, lost, topics_note) + ")")
    info.note = _join(info.note, reading.note, lost, topics_note, metadata_note)
    return info
