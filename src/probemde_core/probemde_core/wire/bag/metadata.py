"""rosbag2's bag metadata (``metadata.yaml`` and the MCAP ``rosbag2`` metadata record), version 9 (Jazzy)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import yaml

from .qos import QosProfile

#: The rosbag2 metadata version ROS 2 Jazzy writes (QoS policies by name).
METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"


def ros_distro() -> str:
    """The ROS distribution recorded in the bag: $ROS_DISTRO, else jazzy (our wheels)."""
    return os.environ.get("ROS_DISTRO") or "jazzy"


@dataclass
class TopicRecord:
    """What rosbag2 keeps per topic."""

    name: str
    type_name: str
    qos: list[QosProfile]
    type_hash: str = ""
    message_count: int = 0
    serialization_format: str = "cdr"


@dataclass
class BagMetadata:
    """The fields of rosbag2's ``BagMetadata`` that one MCAP file needs."""

    relative_path: str
    topics: list[TopicRecord] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0
    message_count: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The inner node, keys in rosbag2's order (Jazzy ``YAML::convert<BagMetadata>::encode``)."""
        duration = max(0, self.end_ns - self.start_ns) if self.message_count else 0
        start = self.start_ns if self.message_count else 0
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type_name,
                                    "serialization_format": t.serialization_format,
                                    "offered_qos_profiles": [q.to_dict() for q in t.qos],
                                    "type_description_hash": t.type_hash},
                 "message_count": t.message_count}
                for t in self.topics],
            "compression_format": "",     # MCAP chunk compression is internal to the file
            "compression_mode": "",
            "relative_file_paths": [self.relative_path],
            "files": [{"path": self.relative_path,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": self.message_count}],
            "custom_data": None,
            "ros_distro": ros_distro(),
        }

    def dump(self) -> str:
        """The inner node as YAML (the ``serialized_metadata`` of the MCAP ``rosbag2`` record)."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    def dump_file(self) -> str:
        """The text of ``metadata.yaml``."""
        return yaml.safe_dump({"rosbag2_bagfile_information": self.to_dict()},
                              sort_keys=False, default_flow_style=False)
