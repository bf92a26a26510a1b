"""Read an MCAP file record by record, front to back, without its summary: the recovery path.

A bag cut short by a crash has no summary, footer or end magic, and its last record is cut
off. This scanner walks the data section, decompresses every complete chunk, and from an
incomplete last chunk still takes every message whose bytes made it to disk (lz4 and zstd
decompress block by block). It never raises on the truncation itself; it reports what it lost.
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

from .errors import BagError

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
    cut_offset: int = 0              # file offset where that record starts
    cut_bytes_missing: int = 0       # how many bytes that record lacks
    partial_chunk_messages: int = 0  # messages recovered from the cut chunk
    corrupt_chunks: int = 0          # complete chunks whose CRC failed (skipped)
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


def _decompress_prefix(compression: str, data: bytes) -> bytes:
    """As much of a (possibly cut) compressed chunk as can be decoded."""
    if compression == "":
        return data
    if compression == "lz4":
        import lz4.frame
        try:
            return lz4.frame.LZ4FrameDecompressor().decompress(data)
        except RuntimeError:
            return b""
    if compression == "zstd":
        try:
            from compression import zstd  # Python >= 3.14
        except ImportError:
            try:
                from backports import zstd
            except ImportError:
                raise BagError("this bag uses zstd chunk compression; install 'backports.zstd' "
                               "or 'zstandard' to read it") from None
        try:
            return zstd.ZstdDecompressor().decompress(data)
        except zstd.ZstdError:
            return b""
    raise BagError(f"unsupported MCAP chunk compression '{compression}'")


def _inner_records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records in a chunk's records section; stops at a cut record."""
    pos, n = 0, len(data)
    while pos + 9 <= n:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > n:
            return
        yield opcode, data[pos + 9: pos + 9 + length]
        pos += 9 + length


class _Scanner:
    def __init__(self, path: Path, report: ScanReport) -> None:
        self.path, self.report = path, report

    def _take(self, opcode: int, body: bytes) -> Message | None:
        r = self.report
        if opcode == Opcode.SCHEMA:
            s = Schema.read(_stream(body))
            r.schemas[s.id] = s
        elif opcode == Opcode.CHANNEL:
            c = Channel.read(_stream(body))
            r.channels[c.id] = c
        elif opcode == Opcode.MESSAGE:
            m = Message.read(_stream(body), len(body))
            r._count(m)
            return m
        return None

    def _chunk(self, body: bytes, complete: bool) -> Iterator[Message]:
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
        self.report.chunk_compression.add(compression)
        data = _decompress_prefix(compression, body[pos + 8: pos + 8 + rlen])
        full = complete and len(data) == size
        if full and crc and zlib.crc32(data) != crc:
            self.report.corrupt_chunks += 1      # damaged, not cut: trust none of it
            return
        for opcode, rec in _inner_records(data):
            msg = self._take(opcode, rec)
            if msg is not None:
                if not full:
                    self.report.partial_chunk_messages += 1
                yield msg

    def messages(self) -> Iterator[Message]:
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
                    if head and not r.footer_seen:
                        r.cut_record, r.cut_offset, r.cut_bytes_missing = "record header", offset, 9 - len(head)
                    return
                opcode, length = struct.unpack("<BQ", head)
                available = size - offset - 9
                body = fh.read(min(length, max(available, 0)))
                complete = len(body) == length
                if not complete:
                    name = Opcode(opcode).name.lower() if opcode in Opcode._value2member_map_ else "unknown"
                    r.cut_record, r.cut_offset, r.cut_bytes_missing = name, offset, length - len(body)
                if opcode == Opcode.CHUNK:
                    yield from self._chunk(body, complete)
                elif complete and opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                    msg = self._take(opcode, body)
                    if msg is not None:
                        yield msg
                elif opcode == Opcode.DATA_END:
                    r.data_end_seen = r.data_end_seen or complete
                elif opcode == Opcode.FOOTER and complete:
                    r.footer_seen = fh.read(8) == MAGIC
                    if not r.footer_seen:
                        r.cut_record, r.cut_offset = "end magic", offset + 9 + length
                    return
                if not complete:
                    return


def scan_messages(path: str | Path, report: ScanReport) -> Iterator[Message]:
    """Every complete message of an MCAP file in file order, filling ``report`` as it goes."""
    return _Scanner(Path(path), report).messages()
