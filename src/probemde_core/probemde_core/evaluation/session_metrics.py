"""Metrics of a recorded session from its bag alone (prediction vs ground-truth topic).

The bag's messages, decoded without ROS and replayed in log-time order into the same
SessionAssembler the live session monitor uses, give the metrics the live session printed.
A damaged bag or a malformed message does not reject the bag: what could not be used is
skipped, counted per topic and named in the returned ``BagReport``.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..camera_calibration import decode_compressed
from ..wire.bag import BagDamagedWarning, BagError, BagInfo, bag_info, decode_cdr, read_bag
from ..wire.bag.allowlist import refused_note, shown
from ..wire.contract import TOPIC_TYPES, TOPICS
from ..wire.messages import cloud_to_numpy, image_to_numpy, stamp_ns, status_records
from .session_record import SessionAssembler

IMAGE_TOPICS = {TOPICS["depth"]: ("depth", "32FC1"), TOPICS["variance"]: ("variance", "32FC1"),
                TOPICS["gradient"]: ("gradient", "32FC1"), TOPICS["ground_truth"]: ("ground_truth", "32FC1"),
                TOPICS["image"]: ("rgb", ("rgb8", "bgr8")), TOPICS["image_compressed"]: ("rgb", "compressed")}
STATUS_TOPIC = TOPICS["status"]
TARGETS_TOPIC = TOPICS["targets"]
REQUIRED = (TOPICS["depth"], TOPICS["variance"], TOPICS["gradient"], STATUS_TOPIC)
#: topics that must have their contract type; any other topic read with another type is skipped with a warning
EXPECTED_TYPES = {t: TOPIC_TYPES[t] for t in (*REQUIRED, TARGETS_TOPIC)}


@dataclass
class BagReport:
    """What of a bag could not be used: its damage (truncation, corrupt chunks), topics of a type not allowed, and
    malformed messages per topic."""

    damage: list[str] = field(default_factory=list)          # damage notes and topics skipped for their type
    skipped: dict[str, int] = field(default_factory=dict)     # topic -> messages (or statuses) skipped
    first_problem: str = ""

    def skip(self, topic: str, problem: str) -> None:
        """Count one message of ``topic`` that cannot be used, keeping the first problem to name it."""
        self.skipped[topic] = self.skipped.get(topic, 0) + 1
        self.first_problem = self.first_problem or f"{topic}: {problem}"

    @property
    def skipped_total(self) -> int:
        """Messages skipped as malformed, all topics together."""
        return sum(self.skipped.values())

    def warnings(self) -> list[str]:
        """One line per problem, for the user: the damage notes, then the malformed-message count."""
        out = list(self.damage)
        if self.skipped_total:
            per = ", ".join(f"{n} on {t}" for t, n in sorted(self.skipped.items()))
            out.append(f"skipped {self.skipped_total} malformed message(s) ({per}); the first: {self.first_problem}")
        return out


def _topics_to_read(path: str | os.PathLike, info: BagInfo, report: BagReport) -> list[str]:
    """The session topics to read: BagError unless the bag has the required ones, each with its contract type;
    an optional topic of another type is left out, with a warning in ``report`` (a bag's types are data)."""
    missing = [t for t in REQUIRED if t not in info.topics]
    if missing:
        raise BagError(f"bag '{path}' is not a ProbeMDE session: it lacks {', '.join(missing)}")
    for topic, type_name in EXPECTED_TYPES.items():
        if topic in info.topics and info.topics[topic].type_name != type_name:
            raise BagError(f"topic {topic} in '{path}' is {shown(info.topics[topic].type_name)}, "
                           f"expected {type_name}")
    wanted = []
    for t in (*IMAGE_TOPICS, STATUS_TOPIC, TARGETS_TOPIC):
        if t in info.topics and info.topics[t].type_name != TOPIC_TYPES[t]:
            report.damage.append(refused_note(t, info.topics[t].type_name))
        elif t in info.topics:
            wanted.append(t)
    return wanted


def _add_message(assembler: SessionAssembler, topic: str, msg: Any, report: BagReport) -> None:
    """Feed one decoded message to the assembler; ValueError if its content is malformed."""
    if topic in IMAGE_TOPICS:
        kind, enc = IMAGE_TOPICS[topic]
        image = decode_compressed(bytes(msg.data), msg.format) if enc == "compressed" else image_to_numpy(msg, enc)
        assembler.add_image(kind, stamp_ns(msg.header.stamp), image)
    elif topic == STATUS_TOPIC:
        for record in status_records(msg, lambda exc: report.skip(topic, str(exc))):
            assembler.add_record(record)
    else:
        cols = cloud_to_numpy(msg, ("u", "v"))
        assembler.add_targets(np.stack([cols["u"], cols["v"]], 1).round())


def assemble_bag(path: str | os.PathLike) -> tuple[SessionAssembler, BagInfo, BagReport]:
    """Rebuild a session's per-iteration record from a bag, skipping (and counting) what cannot be used.

    BagError if the bag is no session bag or holds no completed planning iteration.
    """
    info = bag_info(path)
    report = BagReport(damage=[info.note] if info.damaged else [])
    wanted = _topics_to_read(path, info, report)
    assembler = SessionAssembler(expect_ground_truth=TOPICS["ground_truth"] in wanted)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagDamagedWarning)        # the report carries the notes
        reading = read_bag(path, wanted, info=info)
        for m in reading:
            try:
                _add_message(assembler, m.topic, decode_cdr(m.type_name, m.data), report)
            except (BagError, ValueError) as exc:                 # undecodable CDR, bad image or cloud
                report.skip(m.topic, str(exc))
    report.damage += [reading.note] if reading.note else []
    if not assembler.snapshots:
        problems = "; ".join(report.warnings())
        raise BagError(f"bag '{path}' holds no completed planning iteration" + (f" ({problems})" if problems else ""))
    return assembler, info, report
