"""ROS 2 bag I/O without a ROS runtime: rosbag2-compatible MCAP writing, reading, recovery and decoding.

A bag is either a single ``.mcap`` file or a rosbag2 directory ``NAME/`` with ``NAME_0.mcap`` and
``metadata.yaml`` (what ``ros2 bag record`` writes). The MCAP file uses profile ``ros2``, one
``ros2msg`` schema per type (rosbag2's concatenated definition text), ``cdr`` channels with
``offered_qos_profiles`` and ``topic_type_hash`` metadata, lz4-compressed indexed chunks,
statistics and a summary, plus rosbag2's ``rosbag2`` metadata record (version 9, Jazzy).
A damaged bag (cut short by a crash, a corrupt chunk or summary) is read as far as it goes, with a
``BagDamagedWarning`` naming what was skipped; ``recover_bag`` writes a finished copy of it.
A bag is data: decoding (and replay) takes only message types of an allowlist of installed packages
(``allowlist.py``), never a module or a definition the bag names.
"""
from .cdr import decode_cdr
from .bag_errors import BagDamagedWarning, BagError, BagMetadataError, BagTruncatedWarning
from .metadata import METADATA_VERSION
from .msgdef import message_definition, normalize_type_name, type_description_hash
from .playback import PlaybackClock, playback_qos
from .qos import QosProfile, qos_from_yaml, qos_to_yaml
from .reader import BagInfo, BagMessage, BagReading, TopicInfo, bag_files, bag_info, read_bag
from .recover import check_destination, recover_bag
from .writer import BagWriter, bag_file_paths

__all__ = [
    "METADATA_VERSION",
    "BagDamagedWarning",
    "BagError",
    "BagInfo",
    "BagMessage",
    "BagMetadataError",
    "BagReading",
    "BagTruncatedWarning",
    "BagWriter",
    "PlaybackClock",
    "QosProfile",
    "TopicInfo",
    "bag_file_paths",
    "bag_files",
    "bag_info",
    "check_destination",
    "decode_cdr",
    "message_definition",
    "normalize_type_name",
    "playback_qos",
    "qos_from_yaml",
    "qos_to_yaml",
    "read_bag",
    "recover_bag",
    "type_description_hash",
]
