"""Read rosbag2 MCAP bags (ours or any ROS 2 recorder's) without a ROS runtime.

``bag_info`` summarises a bag; ``read_bag`` yields its messages as CDR bytes in log-time order.
A bag is a ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` + ``*.mcap``). A file cut
short by a crash is read through the recovery scanner: every complete message is returned and
a ``BagTruncatedWarning`` says what was lost. Damage is survived the same way: a summary that
fails its CRC (or does not parse) sends the file through the scanner, and a chunk that fails to
decompress or its CRC is skipped and counted; a ``BagDamagedWarning`` names what was skipped.
"""
from __future__ import annotations

import heapq
import re
import struct
import warnings
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import IO, Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Message
from mcap.stream_reader import breakup_chunk

from .bag_errors import BagDamagedWarning, BagError, BagMetadataError, BagTruncatedWarning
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
    use_scan: bool      # no usable summary (truncated, damaged, or chunks this mcap build cannot decompress)
    topics_by_channel: dict[int, str] = field(default_factory=dict)   # scanned files: channel id -> topic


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
    note: str = ""              # what was lost, when the bag is truncated or corrupt ('' otherwise)
    ros_distro: str = ""
    corrupt: bool = False       # a damaged summary, chunk or record was skipped (see note)
    _file_infos: list[_FileInfo] = field(default_factory=list, repr=False)

    @property
    def damaged(self) -> bool:
        """True if part of the bag could not be read (truncated or corrupt); ``note`` says what."""
        return self.truncated or self.corrupt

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
            "compression": self.compression, "truncated": self.truncated, "corrupt": self.corrupt,
            "note": self.note,
            "topics": {n: {"type": t.type_name, "message_count": t.message_count,
                           "qos": [q.to_dict() for q in t.qos], "type_hash": t.type_hash}
                       for n, t in self.topics.items()},
        }


# -- locating the files of a bag -----------------------------------------------------------------

def _natural_key(p: Path) -> tuple:
    return tuple(int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name))


def _yaml_problem(exc: Exception) -> str:
    """One line naming what is wrong in a YAML text (PyYAML's own messages span several lines)."""
    mark = getattr(exc, "problem_mark", None)
    if isinstance(exc, yaml.MarkedYAMLError) and mark is not None:
        return f"{exc.problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())


def _listed_files(p: Path, meta: Path) -> list[Path]:
    """The files a rosbag2 ``metadata.yaml`` lists; BagMetadataError if it is unreadable or a file is missing."""
    hint = f"'probemde bag repair {p}' writes a repaired copy"
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        names = [Path(str(n)).name for n in info["relative_file_paths"]]
        storage = str(info.get("storage_identifier", ""))
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise BagMetadataError(f"'{meta}' is not a valid rosbag2 metadata file ({exc.__class__.__name__}: "
                               f"{_yaml_problem(exc)})", hint) from None
    if storage != "mcap":
        raise BagError(f"bag '{p}' uses rosbag2 storage '{storage}'; only mcap bags are supported")
    files = [p / n for n in names]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise BagMetadataError(f"bag '{p}' is incomplete: missing {', '.join(missing)}", hint)
    return files


def bag_files(path: str | Path, use_metadata: bool = True) -> list[Path]:
    """The MCAP files of a bag: the file itself, or those a rosbag2 directory lists (or holds).

    ``use_metadata=False`` ignores a directory's metadata.yaml and takes its ``.mcap`` files (repair).
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag '{p}' does not exist")
    if p.is_file():
        return [p]
    meta = p / METADATA_FILE
    if use_metadata and meta.is_file():
        files = _listed_files(p, meta)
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
    orphans: int = 0        # scanned messages of channels whose definition was lost with a damaged chunk
    problem: str = ""       # why the summary could not be used, when it is damaged ('' if absent or fine)


_FOOTER = struct.Struct("<BQQQI")     # opcode, length, summary start, summary offset start, summary crc


def _summary_damage(fh: IO[bytes], size: int) -> str:
    """Why the summary section of a file with a footer is damaged ('' if its CRC matches or is not recorded)."""
    if size < 8 + _FOOTER.size + 8:
        return ""
    fh.seek(size - 8 - _FOOTER.size)
    footer = fh.read(_FOOTER.size)
    opcode, length, summary_start, _, crc = _FOOTER.unpack(footer)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
        return "its footer is damaged"
    if summary_start == 0 or crc == 0:
        return ""
    if not 8 <= summary_start <= size - 8 - _FOOTER.size:
        return "its footer points outside the file"
    fh.seek(summary_start)
    covered = fh.read(size - 8 - _FOOTER.size - summary_start) + footer[:-4]   # up to the footer's crc field
    return "" if zlib.crc32(covered) == crc else "its summary (index) fails its CRC check"


def _ros_distro(reader: SeekingReader) -> str:
    """The ROS distribution the rosbag2 metadata record names ('' if none or unreadable)."""
    distro = ""
    try:
        for md in reader.iter_metadata():
            if md.name == "rosbag2":
                meta = yaml.safe_load(md.metadata.get("serialized_metadata", "")) or {}
                distro = str(meta.get("ros_distro", "") or md.metadata.get("ROS_DISTRO", ""))
    except Exception:   # metadata is optional; a bad record must not hide the messages
        pass
    return distro


def _read_summary(path: Path) -> tuple[_Parsed | None, str]:
    """From the summary section, or (None, why) when the file has no usable one and must be scanned.

    ``why`` is '' when the summary is simply absent (a file cut short) or unusable here (compression
    this install cannot decompress, no chunk index), and names the damage when it is corrupt.
    """
    try:
        with open(path, "rb") as fh:
            size = fh.seek(0, 2)
            if size < 16:
                return None, ""
            fh.seek(-8, 2)
            if fh.read(8) != MAGIC:
                return None, ""
            problem = _summary_damage(fh, size)
            if problem:
                return None, problem
            fh.seek(0)
            reader = SeekingReader(fh)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None, ""
            compression = {c.compression for c in summary.chunk_indexes}
            if not all(_can_decompress(c) for c in compression):
                return None, ""
            if summary.statistics.message_count and not summary.chunk_indexes:
                return None, ""          # messages outside chunks: only a front-to-back read finds them
            distro = _ros_distro(reader)
    except Exception as exc:    # footer/summary damaged without a CRC to tell: the scanner copes
        return None, f"its summary (index) cannot be read ({exc.__class__.__name__})"
    st = summary.statistics
    return _Parsed(summary.schemas, summary.channels, dict(st.channel_message_counts), st.message_count,
                   st.message_start_time, st.message_end_time, compression, distro), ""


def _scan_summary(path: Path, problem: str = "") -> _Parsed:
    """Counts and time span per channel by scanning the file; messages of channels never defined are orphans."""
    report = ScanReport()
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    for msg in scan_messages(path, report):
        c, t = msg.channel_id, msg.log_time
        counts[c] = counts.get(c, 0) + 1
        first[c], last[c] = min(first.get(c, t), t), max(last.get(c, t), t)
    known = {c: n for c, n in counts.items() if c in report.channels}
    total = sum(known.values())
    return _Parsed(report.schemas, report.channels, known, total, min((first[c] for c in known), default=0),
                   max((last[c] for c in known), default=0), report.chunk_compression, report=report,
                   orphans=report.message_count - total, problem=problem)


def _log_time(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _losses(parsed: _Parsed) -> list[str]:
    """What the scan of a damaged file skipped, as phrases ('3 corrupt chunk(s) (40 messages)')."""
    r = parsed.report
    assert r is not None
    out = []
    if r.corrupt_chunks:
        out.append(f"{r.corrupt_chunks} corrupt chunk(s) ({r.corrupt_messages} messages)")
    if r.corrupt_records:
        out.append(f"{r.corrupt_records} unreadable record(s)")
    if parsed.orphans:
        out.append(f"{parsed.orphans} message(s) of channels whose definition was lost")
    return out


def _truncation_note(path: Path, parsed: _Parsed) -> str:
    r = parsed.report
    assert r is not None
    n = parsed.message_count
    span = (f" up to t={(parsed.end_ns - parsed.start_ns) / 1e9:.3f} s after its first message "
            f"(log time {_log_time(parsed.end_ns)} s)" if n else "")
    losses = _losses(parsed)
    if r.data_end_seen:
        skipped = f"; skipped {', '.join(losses)}" if losses else ""
        return (f"bag truncated: '{path}' lacks its summary (index) but its data section is complete; "
                f"recovered all {n} messages{span}{skipped}")
    where = {"record header": "inside a record header", "end magic": "inside its closing magic bytes"}.get(
        r.cut_record, f"inside a {r.cut_record} record" if r.cut_record else "after a complete record")
    lost = ["the rest of that record"] if r.cut_record else []
    if r.partial_chunk_messages:
        lost[0] += f" ({r.partial_chunk_messages} complete messages were recovered from it)"
    lost += losses + ["whatever the recorder had not yet written to disk"]
    return (f"bag truncated: '{path}' ends {where} at byte {r.cut_offset}, without closing its data section; "
            f"summary missing; recovered {n} complete messages{span}; lost: {', '.join(lost[:-1])}"
            f"{' and ' if len(lost) > 1 else ''}{lost[-1]}")


def _damage_note(path: Path, parsed: _Parsed) -> str:
    """The note of a complete file that was damaged inside (empty when nothing was skipped)."""
    losses = _losses(parsed)
    if not parsed.problem and not losses:
        return ""
    why = f"{parsed.problem}, so it was read front to back" if parsed.problem else "it was read front to back"
    skipped = f"; skipped {', '.join(losses)}" if losses else ""
    return f"bag damaged: '{path}': {why}; recovered {parsed.message_count} messages{skipped}"


@dataclass
class _FileSummary:
    parsed: _Parsed
    info: _FileInfo
    truncated: bool = False
    corrupt: bool = False
    note: str = ""          # what was lost ('' if nothing)


def _file_summary(f: Path) -> _FileSummary:
    """One file's topics and counts, how to read it, and what of it is lost (by its summary, else by a scan)."""
    parsed, problem = _read_summary(f)
    if parsed is not None:
        return _FileSummary(parsed, _FileInfo(f, False))
    parsed = _scan_summary(f, problem)
    assert parsed.report is not None
    by_channel = {cid: ch.topic for cid, ch in parsed.channels.items()}
    truncated = parsed.report.truncated
    note = _truncation_note(f, parsed) if truncated else _damage_note(f, parsed)
    return _FileSummary(parsed, _FileInfo(f, True, by_channel), truncated, bool(problem or _losses(parsed)), note)


def _add_topics(topics: dict[str, TopicInfo], parsed: _Parsed, path: str | Path) -> None:
    """Merge one file's channels into ``topics`` (counts add up); BagError if a topic changes type."""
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


# -- public API --------------------------------------------------------------------------------

def bag_info(path: str | Path, use_metadata: bool = True) -> BagInfo:
    """Topics, types, counts, time span, profile and damage (truncation, corruption) of a bag.

    ``use_metadata=False`` ignores a directory's metadata.yaml (see ``bag_files``).
    """
    files = bag_files(path, use_metadata)
    topics: dict[str, TopicInfo] = {}
    infos: list[_FileInfo] = []
    notes: list[str] = []
    total, start, end = 0, None, None
    compression: set[str] = set()
    library, distro, truncated, corrupt = "", "", False, False
    for f in files:
        _, library = _check_header(f)
        fs = _file_summary(f)
        parsed = fs.parsed
        truncated, corrupt = truncated or fs.truncated, corrupt or fs.corrupt
        notes += [fs.note] if fs.note else []
        infos.append(fs.info)
        distro = distro or parsed.ros_distro
        compression |= parsed.compression
        _add_topics(topics, parsed, path)
        if parsed.message_count:
            total += parsed.message_count
            start = parsed.start_ns if start is None else min(start, parsed.start_ns)
            end = parsed.end_ns if end is None else max(end, parsed.end_ns)
    return BagInfo(Path(path), files, "ros2", library, topics, total, start or 0, end or 0,
                   sorted(c or "none" for c in compression), truncated, " | ".join(notes), distro,
                   corrupt, infos)


def read_bag(path: str | Path, topics: Iterable[str] | str | None = None,
             info: BagInfo | None = None) -> BagReading:
    """Messages of a bag as (topic, type_name, cdr_bytes, log_time_ns), in log-time order.

    ``topics`` limits the topics (each must be in the bag). A truncated bag warns with
    ``BagTruncatedWarning`` and yields its complete messages in file order; a bag with a damaged
    summary warns with ``BagDamagedWarning`` and is read the same way. Chunks found corrupt while
    reading are skipped: the returned ``BagReading`` counts them, and warns when it is exhausted.
    Errors about the bag are raised here, before the first message.
    """
    info = info or bag_info(path)
    chosen = set(info.select(topics))
    if info.damaged:
        warnings.warn(info.note, BagTruncatedWarning if info.truncated else BagDamagedWarning, stacklevel=2)
    return BagReading(info, chosen)


class BagReading(Iterator[BagMessage]):
    """The messages ``read_bag`` yields, and the corrupt chunks it skipped on the way (known once exhausted)."""

    def __init__(self, info: BagInfo, chosen: set[str]) -> None:
        self.info = info
        self.corrupt_chunks = 0      # chunks that failed to decompress or their CRC while reading
        self.skipped_messages = 0    # messages of the chosen topics that the summary counts in them
        self._messages = self._iterate(chosen)

    def __next__(self) -> BagMessage:
        return next(self._messages)

    @property
    def note(self) -> str:
        """What reading skipped ('' if nothing): the warning it gave."""
        if not self.corrupt_chunks:
            return ""
        return (f"bag damaged: skipped {self.corrupt_chunks} corrupt chunk(s) of '{self.info.path}' "
                f"({self.skipped_messages} messages) while reading; the rest was read")

    def _iterate(self, chosen: set[str]) -> Iterator[BagMessage]:
        for f in self.info._file_infos:
            if f.use_scan:
                yield from self._scanned(f, chosen)
            else:
                yield from self._indexed(f.path, chosen)
        if self.corrupt_chunks:
            warnings.warn(self.note, BagDamagedWarning, stacklevel=2)

    def _scanned(self, f: _FileInfo, chosen: set[str]) -> Iterator[BagMessage]:
        """A file without a usable summary, front to back (its damage was counted by ``bag_info``)."""
        for msg in scan_messages(f.path, ScanReport()):
            topic = f.topics_by_channel.get(msg.channel_id)
            if topic is not None and topic in chosen:
                yield BagMessage(topic, self.info.topics[topic].type_name, msg.data, msg.log_time)

    def _indexed(self, path: Path, chosen: set[str]) -> Iterator[BagMessage]:
        """A file by its chunk index in log-time order, skipping (and counting) chunks that are damaged."""
        with open(path, "rb") as fh:
            summary = SeekingReader(fh).get_summary()
            assert summary is not None and summary.statistics is not None   # bag_info checked it
            channels = {cid: ch for cid, ch in summary.channels.items() if ch.topic in chosen}
            expected = sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in channels)
            corrupt_before, read = self.corrupt_chunks, 0
            for channel, msg in self._merged(fh, summary.chunk_indexes, channels):
                read += 1
                yield BagMessage(channel.topic, self.info.topics[channel.topic].type_name, msg.data, msg.log_time)
            if self.corrupt_chunks > corrupt_before:
                self.skipped_messages += max(0, expected - read)

    def _merged(self, fh: IO[bytes], chunk_indexes: list[ChunkIndex],
                channels: dict[int, Channel]) -> Iterator[tuple[Channel, Message]]:
        """Messages of ``channels`` in log-time order (ties by file position), each chunk loaded when its turn comes."""
        heap: list[tuple[int, int, int, Any]] = [
            (ci.message_start_time, ci.chunk_start_offset, -1, ci) for ci in chunk_indexes
            if not ci.message_index_offsets or channels.keys() & ci.message_index_offsets.keys()]
        heapq.heapify(heap)
        while heap:
            _, offset, position, item = heapq.heappop(heap)
            if position >= 0:
                yield channels[item.channel_id], item
                continue
            for k, msg in enumerate(self._chunk_messages(fh, item)):
                if msg.channel_id in channels:
                    heapq.heappush(heap, (msg.log_time, offset, k, msg))

    def _chunk_messages(self, fh: IO[bytes], index: ChunkIndex) -> list[Message]:
        """The messages of one chunk, CRC checked; [] (and counted) if the chunk is damaged."""
        try:
            fh.seek(index.chunk_start_offset)
            opcode, length = struct.unpack("<BQ", fh.read(9))
            if opcode != Opcode.CHUNK or 9 + length != index.chunk_length:
                raise ValueError("no chunk where the index says")
            chunk = Chunk.read(ReadDataStream(BytesIO(fh.read(length))))
            return [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        except Exception:   # lz4/zstd errors, CRC mismatch, bytes that do not parse: all mean a damaged chunk
            self.corrupt_chunks += 1
            return []
