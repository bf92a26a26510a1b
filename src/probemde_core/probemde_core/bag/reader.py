"""Read rosbag2 MCAP bags (ours or any ROS 2 recorder's) without a ROS runtime.

``bag_info`` summarises a bag; ``read_bag`` yields its messages as CDR bytes in log-time order.
A bag is a ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` + ``*.mcap``). A file cut
short by a crash is read through the recovery scanner: every complete message is returned and
a ``BagTruncatedWarning`` says what was lost.
"""
from __future__ import annotations

import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.reader import SeekingReader

from .errors import BagError, BagTruncatedWarning
from .metadata import METADATA_FILE
from .qos import QosProfile, qos_from_yaml
from .scan import MAGIC, ScanReport, scan_messages


class BagMessage(NamedTuple):
    """One recorded message: topic, 'pkg/msg/Type', CDR bytes, receive (log) time in ns."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int


@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic."""

    name: str
    type_name: str
    message_count: int
    qos: tuple[QosProfile, ...]
    type_hash: str = ""
    definition: str = ""
    definition_encoding: str = "ros2msg"
    message_encoding: str = "cdr"


@dataclass
class _FileInfo:
    path: Path
    use_scan: bool      # no usable summary (truncated, or chunks this mcap build cannot decompress)


@dataclass
class BagInfo:
    """Summary of a bag: files, profile, topics with types and counts, time span, truncation."""

    path: Path
    files: list[Path]
    profile: str
    library: str
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int
    end_ns: int
    compression: list[str]
    truncated: bool = False
    note: str = ""
    ros_distro: str = ""
    _file_infos: list[_FileInfo] = field(default_factory=list, repr=False)

    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message's log time."""
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    @property
    def types(self) -> dict[str, str]:
        """Topic -> message type."""
        return {name: t.type_name for name, t in self.topics.items()}

    def select(self, topics: Iterable[str] | str | None = None) -> list[str]:
        """The topics to read (all when None), each checked to be in the bag and CDR-encoded."""
        if topics is None:
            chosen = sorted(self.topics)
        else:
            chosen = sorted({topics} if isinstance(topics, str) else set(topics))
            missing = [t for t in chosen if t not in self.topics]
            if missing:
                have = ", ".join(sorted(self.topics)) or "none"
                raise BagError(f"bag '{self.path}' has no topic {', '.join(missing)} (it has: {have})")
        for t in chosen:
            if self.topics[t].message_encoding != "cdr":
                raise BagError(f"topic '{t}' in bag '{self.path}' is encoded as "
                               f"'{self.topics[t].message_encoding}', not cdr")
        return chosen

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly summary."""
        return {
            "path": str(self.path), "files": [str(f) for f in self.files], "profile": self.profile,
            "library": self.library, "ros_distro": self.ros_distro, "message_count": self.message_count,
            "start_ns": self.start_ns, "end_ns": self.end_ns, "duration_s": self.duration_ns / 1e9,
            "compression": self.compression, "truncated": self.truncated, "note": self.note,
            "topics": {n: {"type": t.type_name, "message_count": t.message_count,
                           "qos": [q.to_dict() for q in t.qos], "type_hash": t.type_hash}
                       for n, t in self.topics.items()},
        }


# -- locating the files of a bag -----------------------------------------------------------------

def _natural_key(p: Path) -> tuple:
    return tuple(int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name))


def bag_files(path: str | Path) -> list[Path]:
    """The MCAP files of a bag: the file itself, or those a rosbag2 directory lists (or holds)."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag '{p}' does not exist")
    if p.is_file():
        return [p]
    meta = p / METADATA_FILE
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            names = list(info["relative_file_paths"])
            storage = info.get("storage_identifier", "")
        except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f"'{meta}' is not a valid rosbag2 metadata file ({exc.__class__.__name__}: {exc})") from None
        if storage != "mcap":
            raise BagError(f"bag '{p}' uses rosbag2 storage '{storage}'; only mcap bags are supported")
        files = [p / Path(n).name for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"bag '{p}' is incomplete: missing {', '.join(missing)}")
        if files:
            return files
    files = sorted(p.glob("*.mcap"), key=_natural_key)
    if not files:
        raise BagError(f"'{p}' is a directory without .mcap files, not a rosbag2 MCAP bag")
    return files


# -- one file ----------------------------------------------------------------------------------

def _check_header(path: Path) -> tuple[str, str]:
    """(profile, library) from the Header record; BagError unless this is a ros2-profile MCAP file."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise BagError(f"cannot read bag file '{path}': {exc.strerror}") from None
    if not head:
        raise BagError(f"bag file '{path}' is empty")
    if head[:8] != MAGIC:
        raise BagError(f"'{path}' is not an MCAP file (it does not start with the MCAP magic bytes)")
    try:
        if head[8] != 0x01:
            raise ValueError
        length = int.from_bytes(head[9:17], "little")
        if len(head) < 17 + length and len(head) < 4096:
            raise BagError(f"bag file '{path}' is cut off inside its MCAP header: it holds no messages")
        body = head[17:17 + length]
        plen = int.from_bytes(body[0:4], "little")
        profile = body[4:4 + plen].decode("utf-8")
        llen = int.from_bytes(body[4 + plen:8 + plen], "little")
        library = body[8 + plen:8 + plen + llen].decode("utf-8")
    except (IndexError, ValueError, UnicodeDecodeError):
        raise BagError(f"'{path}' is not a readable MCAP file (malformed header)") from None
    if profile != "ros2":
        raise BagError(f"'{path}' is an MCAP file with profile '{profile or '(none)'}', "
                       "not a ROS 2 bag (profile 'ros2')")
    return profile, library


def _can_decompress(compression: str) -> bool:
    if compression in ("", "lz4"):
        return True
    try:
        import zstandard  # noqa: F401  (what the mcap reader uses for zstd chunks)
        return True
    except ImportError:
        return False


@dataclass
class _Parsed:
    schemas: dict
    channels: dict
    counts: dict[int, int]
    message_count: int
    start_ns: int
    end_ns: int
    compression: set[str]
    ros_distro: str = ""
    report: ScanReport | None = None


def _read_summary(path: Path) -> _Parsed | None:
    """From the summary section; None when the file has no usable summary (then scan it)."""
    try:
        with open(path, "rb") as fh:
            if fh.seek(0, 2) < 16:
                return None
            fh.seek(-8, 2)
            if fh.read(8) != MAGIC:
                return None
            fh.seek(0)
            reader = SeekingReader(fh)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            compression = {c.compression for c in summary.chunk_indexes}
            if not all(_can_decompress(c) for c in compression):
                return None
            distro = ""
            try:
                for md in reader.iter_metadata():
                    if md.name == "rosbag2":
                        meta = yaml.safe_load(md.metadata.get("serialized_metadata", "")) or {}
                        distro = str(meta.get("ros_distro", "") or md.metadata.get("ROS_DISTRO", ""))
            except Exception:   # metadata is optional; a bad record must not hide the messages
                pass
    except Exception:           # footer/summary damaged: the scanner copes
        return None
    st = summary.statistics
    return _Parsed(summary.schemas, summary.channels, dict(st.channel_message_counts), st.message_count,
                   st.message_start_time, st.message_end_time, compression, distro)


def _scan_summary(path: Path) -> _Parsed:
    report = ScanReport()
    counts: dict[int, int] = {}
    for msg in scan_messages(path, report):
        counts[msg.channel_id] = counts.get(msg.channel_id, 0) + 1
    return _Parsed(report.schemas, report.channels, counts, report.message_count,
                   report.start_ns or 0, report.end_ns or 0, report.chunk_compression, report=report)


def _log_time(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _truncation_note(path: Path, parsed: _Parsed) -> str:
    r = parsed.report
    assert r is not None
    n = parsed.message_count
    span = (f" up to t={(parsed.end_ns - parsed.start_ns) / 1e9:.3f} s after its first message "
            f"(log time {_log_time(parsed.end_ns)} s)" if n else "")
    if r.data_end_seen:
        return (f"bag truncated: '{path}' lacks its summary (index) but its data section is complete; "
                f"recovered all {n} messages{span}")
    where = {"record header": "inside a record header", "end magic": "inside its closing magic bytes"}.get(
        r.cut_record, f"inside a {r.cut_record} record" if r.cut_record else "without closing its data section")
    lost = "the rest of that record"
    if r.partial_chunk_messages:
        lost += f" ({r.partial_chunk_messages} complete messages were recovered from it)"
    if r.corrupt_chunks:
        lost += f", {r.corrupt_chunks} corrupt chunk(s)"
    return (f"bag truncated: '{path}' ends {where} at byte {r.cut_offset}; summary missing; "
            f"recovered {n} complete messages{span}; lost: {lost}, and whatever the recorder "
            "had not yet written to disk")


# -- public API --------------------------------------------------------------------------------

def bag_info(path: str | Path) -> BagInfo:
    """Topics, types, counts, time span, profile and truncation state of a bag."""
    files = bag_files(path)
    topics: dict[str, TopicInfo] = {}
    infos: list[_FileInfo] = []
    notes: list[str] = []
    total, start, end = 0, None, None
    compression: set[str] = set()
    library, distro, truncated = "", "", False
    for f in files:
        _, library = _check_header(f)
        parsed = _read_summary(f)
        use_scan = parsed is None
        if parsed is None:
            parsed = _scan_summary(f)
            if parsed.report is not None and parsed.report.truncated:
                truncated = True
                notes.append(_truncation_note(f, parsed))
        infos.append(_FileInfo(f, use_scan))
        distro = distro or parsed.ros_distro
        compression |= parsed.compression
        for cid, ch in parsed.channels.items():
            schema = parsed.schemas.get(ch.schema_id)
            type_name = schema.name if schema is not None else ""
            count = parsed.counts.get(cid, 0)
            old = topics.get(ch.topic)
            if old is not None and old.type_name == type_name:
                topics[ch.topic] = TopicInfo(old.name, old.type_name, old.message_count + count, old.qos,
                                             old.type_hash, old.definition, old.definition_encoding,
                                             old.message_encoding)
                continue
            if old is not None:
                raise BagError(f"bag '{path}' records topic '{ch.topic}' with two types, "
                               f"{old.type_name} and {type_name}")
            try:
                qos = tuple(qos_from_yaml(ch.metadata.get("offered_qos_profiles", "")))
            except BagError:
                qos = ()
            topics[ch.topic] = TopicInfo(
                ch.topic, type_name, count, qos, ch.metadata.get("topic_type_hash", ""),
                schema.data.decode("utf-8", "replace") if schema is not None else "",
                schema.encoding if schema is not None else "", ch.message_encoding)
        if parsed.message_count:
            total += parsed.message_count
            start = parsed.start_ns if start is None else min(start, parsed.start_ns)
            end = parsed.end_ns if end is None else max(end, parsed.end_ns)
    return BagInfo(Path(path), files, "ros2", library, topics, total, start or 0, end or 0,
                   sorted(c or "none" for c in compression), truncated, " | ".join(notes), distro, infos)


def read_bag(path: str | Path, topics: Iterable[str] | str | None = None,
             info: BagInfo | None = None) -> Iterator[BagMessage]:
    """Messages of a bag as (topic, type_name, cdr_bytes, log_time_ns), in log-time order.

    ``topics`` limits the topics (each must be in the bag). A truncated bag warns with
    ``BagTruncatedWarning`` and yields its complete messages in file order.
    Errors about the bag are raised here, before the first message.
    """
    info = info or bag_info(path)
    chosen = set(info.select(topics))
    if info.truncated:
        warnings.warn(info.note, BagTruncatedWarning, stacklevel=2)
    return _iterate(info, chosen)


def _iterate(info: BagInfo, chosen: set[str]) -> Iterator[BagMessage]:
    for f in info._file_infos:
        if f.use_scan:
            report = ScanReport()
            for msg in scan_messages(f.path, report):
                ch = report.channels.get(msg.channel_id)
                if ch is not None and ch.topic in chosen:
                    yield BagMessage(ch.topic, info.topics[ch.topic].type_name, msg.data, msg.log_time)
            continue
        with open(f.path, "rb") as fh:
            for _, channel, msg in SeekingReader(fh).iter_messages(topics=sorted(chosen), log_time_order=True):
                yield BagMessage(channel.topic, info.topics[channel.topic].type_name, msg.data, msg.log_time)
