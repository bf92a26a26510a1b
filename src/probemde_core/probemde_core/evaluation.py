"""Metrics of a recorded session from its bag alone (prediction vs ground-truth topic).

The bag's messages, decoded without ROS and replayed in log-time order into the same
SessionAssembler the live session monitor uses, give the metrics the live session printed.
"""
from __future__ import annotations

import os
import warnings
from typing import Any

import numpy as np

from .bag import BagError, bag_info, decode_cdr, read_bag
from .contract import TOPIC_TYPES, TOPICS, StatusError
from .messages import cloud_to_numpy, image_to_numpy, stamp_ns, status_records
from .session_record import SessionAssembler

IMAGE_TOPICS = {TOPICS["depth"]: ("depth", "32FC1"), TOPICS["variance"]: ("variance", "32FC1"),
                TOPICS["gradient"]: ("gradient", "32FC1"), TOPICS["ground_truth"]: ("ground_truth", "32FC1"),
                TOPICS["image"]: ("rgb", ("rgb8", "bgr8"))}
STATUS_TOPIC = TOPICS["status"]
TARGETS_TOPIC = TOPICS["targets"]
REQUIRED = (TOPICS["depth"], TOPICS["variance"], TOPICS["gradient"], STATUS_TOPIC)
EXPECTED_TYPES = {t: TOPIC_TYPES[t] for t in (TOPICS["depth"], STATUS_TOPIC, TARGETS_TOPIC)}


def assemble_bag(path: str | os.PathLike) -> tuple[SessionAssembler, Any]:
    """Rebuild a session's per-iteration record from a bag; BagError if the bag cannot tell it."""
    info = bag_info(path)
    missing = [t for t in REQUIRED if t not in info.topics]
    if missing:
        raise BagError(f"bag '{path}' is not a ProbeMDE session: it lacks {', '.join(missing)}")
    for topic, type_name in EXPECTED_TYPES.items():
        if topic in info.topics and info.topics[topic].type_name != type_name:
            raise BagError(f"topic {topic} in '{path}' is {info.topics[topic].type_name}, expected {type_name}")
    wanted = [t for t in (*IMAGE_TOPICS, STATUS_TOPIC, TARGETS_TOPIC) if t in info.topics]
    assembler = SessionAssembler(expect_ground_truth=TOPICS["ground_truth"] in info.topics)
    dropped: list[StatusError] = []
    for m in read_bag(path, wanted, info=info):
        msg = decode_cdr(m.type_name, m.data, info.topics[m.topic].definition)
        try:
            if m.topic in IMAGE_TOPICS:
                kind, enc = IMAGE_TOPICS[m.topic]
                assembler.add_image(kind, stamp_ns(msg.header.stamp), image_to_numpy(msg, enc))
            elif m.topic == STATUS_TOPIC:
                for record in status_records(msg, dropped.append):
                    assembler.add_record(record)
            else:
                cols = cloud_to_numpy(msg, ("u", "v"))
                assembler.add_targets(np.stack([cols["u"], cols["v"]], 1).round())
        except ValueError as exc:
            raise BagError(f"bad {m.topic} message in '{path}': {exc}") from None
    if dropped:
        warnings.warn(f"bag '{path}': dropped {len(dropped)} status message(s) that break the contract; the first: "
                      f"{dropped[0]}", stacklevel=2)
    if not assembler.snapshots:
        raise BagError(f"bag '{path}' holds no completed planning iteration")
    return assembler, info
