"""Read an MCAP file record by record, front to back, without its summary: the recovery path.

A bag cut short by a crash has no summary, footer or end magic, and its last record is cut
off. This scanner walks the data section, decompresses every complete chunk, and from an
incomplete last chunk still takes every message whose bytes made it to disk (lz4 and zstd
decompress block by block). It never raises on the truncation itself; it reports what it lost.

It also reads damaged files: a complete chunk that fails to decompress or its CRC is skipped
and counted (with the messages its message indexes list), a record whose bytes do not parse is
skipped and counted, and definitions found only in the summary section fill the gaps.
"""
from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema

from .bag_errors import BagError

MAGIC = b"\x89MCAP0\r\n"
_CHUNK_HEAD = struct.Struct("<QQQI")   # message start, message end, uncompressed size, uncompressed crc


@dataclass
class ScanReport:
    """What a scan found: schemas and channels, message count, and whether (and where) the file ended early."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    data_end_seen: bool = False      # the DataEnd record closes the data section
    footer_seen: bool = False
    cut_record: str = ""             # the kind of record the file ends inside, '' if none
    cut_offset: int = 0              # file offset where that record starts (or where the file ends)
    cut_bytes_missing: int = 0       # how many bytes that record lacks
    partial_chunk_messages: int = 0  # messages recovered from the cut chunk
    corrupt_chunks: int = 0          # complete chunks that failed to decompress or their CRC (skipped)
    corrupt_messages: int = 0        # messages the message indexes list for those chunks (lost)
    corrupt_records: int = 0         # schema, channel or message records whose bytes do not parse (skipped)
    chunk_compression: set[str] = field(default_factory=set)

    @property
    def truncated(self) -> bool:
        """True if the file does not end with a complete footer."""
        return not self.footer_seen

    def _count(self, message: Message) -> None:
        self.message_count += 1
        t = message.log_time
        self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
        self.end_ns = t if self.end_ns is None else max(self.end_ns, t)


def _stream(data: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(data))


def _zstd():
    """The zstd module the scanner decompresses with (stdlib on Python >= 3.14, else backports.zstd)."""
    try:
        from compression import zstd  # Python >= 3.14
    except ImportError:
        try:
            from backports import zstd
        except ImportError:
            raise BagError("this bag uses zstd chunk compression; install 'backports.zstd' "
                           "or 'zstandard' to read it") from None
    return zstd


def _decompress_prefix(compression: str, data: bytes) -> bytes | None:
    """As much of a (possibly cut) compressed chunk as can be decoded; None for a compression MCAP does not define."""
    if compression == "":
        return data
    if compression == "lz4":
        import lz4.frame
        try:
            return lz4.frame.LZ4FrameDecompressor().decompress(data)
        except RuntimeError:
            return b""
    if compression == "zstd":
        zstd = _zstd()
        try:
            return zstd.ZstdDecompressor().decompress(data)
        except zstd.ZstdError:
            return b""
    return None


def _inner_records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records in a chunk's records section; stops at a cut record."""
    pos, n = 0, len(data)
    while pos + 9 <= n:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > n:
            return
        yield opcode, data[pos + 9: pos + 9 + length]
        pos += 9 + length


def _index_entries(body: bytes) -> int:
    """How many messages a MessageIndex record lists (channel id, byte length, then 16 bytes per message)."""
    if len(body) < 6:
        return 0
    (length,) = struct.unpack_from("<I", body, 2)
    return min(length, len(body) - 6) // 16


class _Scanner:
    def __init__(self, path: Path, report: ScanReport) -> None:
        self.path, self.report = path, report
        self.lost_chunk = False      # the last record was a skipped chunk: its message indexes count as lost
        self.in_summary = False      # past DataEnd: only definitions are taken, damage there is not counted

    def _take(self, opcode: int, body: bytes) -> Message | None:
        """Parse one schema, channel or message record; one whose bytes do not parse is counted and skipped."""
        try:
            return self._parse(opcode, body)
        except Exception:   # damaged bytes: mcap raises struct, Unicode, EndOfFile ... errors
            if not self.in_summary:
                self.report.corrupt_records += 1
            return None

    def _parse(self, opcode: int, body: bytes) -> Message | None:
        """The record's content into the report (first definition of an id wins); a message is returned."""
        r = self.report
        if opcode == Opcode.SCHEMA:
            s = Schema.read(_stream(body))
            r.schemas.setdefault(s.id, s)
        elif opcode == Opcode.CHANNEL:
            c = Channel.read(_stream(body))
            r.channels.setdefault(c.id, c)
        elif opcode == Opcode.MESSAGE and not self.in_summary:
            m = Message.read(_stream(body), len(body))
            r._count(m)
            return m
        return None

    def _skip_chunk(self) -> None:
        """A complete chunk is damaged: count it, and the messages its following message indexes list."""
        self.report.corrupt_chunks += 1
        self.lost_chunk = True

    def _chunk(self, body: bytes, complete: bool) -> Iterator[Message]:
        """A chunk's messages: all of a sound one, none of a damaged one, the decodable part of a cut one."""
        if len(body) < _CHUNK_HEAD.size + 4:
            return
        _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
        (clen,) = struct.unpack_from("<I", body, _CHUNK_HEAD.size)
        pos = _CHUNK_HEAD.size + 4
        compression = body[pos: pos + clen].decode("utf-8", "replace")
        pos += clen
        if pos + 8 > len(body):
            return
        (rlen,) = struct.unpack_from("<Q", body, pos)
        data = _decompress_prefix(compression, body[pos + 8: pos + 8 + rlen])
        if data is None:                         # not a compression MCAP defines: a damaged header
            if complete:
                self._skip_chunk()
            return
        self.report.chunk_compression.add(compression)
        full = complete and len(data) == size
        if complete and (not full or (crc and zlib.crc32(data) != crc)):
            self._skip_chunk()                   # damaged, not cut: trust none of it
            return
        for opcode, rec in _inner_records(data):
            msg = self._take(opcode, rec)
            if msg is not None:
                if not full:
                    self.report.partial_chunk_messages += 1
                yield msg

    def _record(self, opcode: int, body: bytes, complete: bool) -> Iterator[Message]:
        """The messages of one top-level record, and what it tells about the file's state."""
        lost_chunk, self.lost_chunk = self.lost_chunk, False
        if opcode == Opcode.CHUNK:
            yield from self._chunk(body, complete)
        elif not complete:
            return
        elif opcode == Opcode.MESSAGE_INDEX:
            if lost_chunk:
                self.report.corrupt_messages += _index_entries(body)
                self.lost_chunk = True
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            msg = self._take(opcode, body)
            if msg is not None:
                yield msg
        elif opcode == Opcode.DATA_END:
            self.report.data_end_seen = self.in_summary = True
        elif opcode < 0x80 and opcode not in Opcode._value2member_map_ and not self.in_summary:
            self.report.corrupt_records += 1     # not a record MCAP defines (0x80+ are private): a damaged header

    def _cut(self, opcode: int, offset: int, missing: int) -> None:
        """Note that the file ends inside this record (its kind, where it starts, how many bytes it lacks)."""
        name = Opcode(opcode).name.lower() if opcode in Opcode._value2member_map_ else "unknown"
        self.report.cut_record, self.report.cut_offset, self.report.cut_bytes_missing = name, offset, missing

    def messages(self) -> Iterator[Message]:
        """Walk the file record by record until its footer, or until it ends inside a record."""
        r = self.report
        try:
            fh = open(self.path, "rb")
        except OSError as exc:
            raise BagError(f"cannot read bag file '{self.path}': {exc.strerror}") from None
        with fh:
            size = fh.seek(0, 2)
            fh.seek(0)
            if fh.read(8) != MAGIC:
                raise BagError(f"'{self.path}' is not an MCAP file")
            while True:
                offset = fh.tell()
                head = fh.read(9)
                if len(head) < 9:
                    r.cut_offset = offset        # where the file ends (a clean record boundary when head is empty)
                    if head:
                        r.cut_record, r.cut_bytes_missing = "record header", 9 - len(head)
                    return
                opcode, length = struct.unpack("<BQ", head)
                body = fh.read(min(length, max(size - offset - 9, 0)))
                complete = len(body) == length
                if not complete:
                    self._cut(opcode, offset, length - len(body))
                yield from self._record(opcode, body, complete)
                if opcode == Opcode.FOOTER and complete:
                    r.footer_seen = fh.read(8) == MAGIC
                    if not r.footer_seen:
                        r.cut_record, r.cut_offset = "end magic", offset + 9 + length
                    return
                if not complete:
                    return


def scan_messages(path: str | Path, report: ScanReport) -> Iterator[Message]:
    """Every complete message of an MCAP file in file order, filling ``report`` as it goes."""
    return _Scanner(Path(path), report).messages()
