"""Metrics of a recorded session from its bag alone (prediction vs ground-truth topic).

The bag's messages, decoded without ROS and replayed in log-time order into the same
SessionAssembler the live session monitor uses, give the metrics the live session printed.
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

from .bag import BagError, bag_info, decode_cdr, read_bag
from .messages import cloud_to_numpy, image_to_numpy, stamp_ns, status_values
from .session_record import SessionAssembler

IMAGE_TOPICS = {"/probemde/depth": ("depth", "32FC1"), "/probemde/variance": ("variance", "32FC1"),
                "/probemde/uncertainty_gradient": ("gradient", "32FC1"),
                "/sim/depth_ground_truth": ("ground_truth", "32FC1"), "/camera/image_raw": ("rgb", ("rgb8", "bgr8"))}
STATUS_TOPIC = "/probemde/status"
TARGETS_TOPIC = "/probemde/probe_targets"
REQUIRED = ("/probemde/depth", "/probemde/variance", "/probemde/uncertainty_gradient", STATUS_TOPIC)
EXPECTED_TYPES = {"/probemde/depth": "sensor_msgs/msg/Image", STATUS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
                  TARGETS_TOPIC: "sensor_msgs/msg/PointCloud2"}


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
    assembler = SessionAssembler(expect_ground_truth="/sim/depth_ground_truth" in info.topics)
    for m in read_bag(path, wanted, info=info):
        msg = decode_cdr(m.type_name, m.data, info.topics[m.topic].definition)
        try:
            if m.topic in IMAGE_TOPICS:
                kind, enc = IMAGE_TOPICS[m.topic]
                assembler.add_image(kind, stamp_ns(msg.header.stamp), image_to_numpy(msg, enc))
            elif m.topic == STATUS_TOPIC:
                for name, phase, values in status_values(msg):
                    assembler.add_status(name, phase, values)
            else:
                cols = cloud_to_numpy(msg, ("u", "v"))
                assembler.add_targets(np.stack([cols["u"], cols["v"]], 1).round())
        except ValueError as exc:
            raise BagError(f"bad {m.topic} message in '{path}': {exc}") from None
    if not assembler.snapshots:
        raise BagError(f"bag '{path}' holds no completed planning iteration")
    return assembler, info
