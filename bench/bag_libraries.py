"""What rosbags and the mcap library recover from damaged bags, next to probemde_core.wire.bag's reader.

Why ``bag/reader.py`` and ``bag/scan.py`` are not rebuilt on those libraries (issue 14): one bag of
``--messages`` std_msgs/String messages in small lz4 chunks (as the session recorder writes them), damaged
the ways a crash or bit rot damages a bag, is read by each reader; a cell gives the messages it returned
before it stopped (and the error it stopped with), of the messages still complete on disk.

    python -m bench.bag_libraries [--messages N]
"""
from __future__ import annotations

import argparse
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

from importlib.metadata import version

from mcap.data_stream import ReadDataStream
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from probemde_core.wire.bag import BagWriter, read_bag

STRING = "std_msgs/msg/String"
T0 = 1_700_000_000_000_000_000


def _write(path: Path, n: int, chunk_size: int) -> list[bytes]:
    """A bag of ``n`` strings 1 ms apart; their CDR."""
    store = get_typestore(Stores.ROS2_JAZZY)
    cls = store.types[STRING]
    data = [store.serialize_cdr(cls(data=f"message {k:04d} " + "x" * 60), STRING) for k in range(n)]
    with BagWriter(path, chunk_size=chunk_size) as w:
        for k, d in enumerate(data):
            w.add_message("/chatter", STRING, d, T0 + k * 1_000_000)
    return data


def _chunks(path: Path) -> list[tuple[int, int]]:
    """(end offset, message count) of each chunk of an intact file."""
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
        assert summary is not None
        out = []
        for c in summary.chunk_indexes:
            fh.seek(c.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(fh)))
            out.append((c.chunk_start_offset + c.chunk_length, sum(isinstance(r, Message) for r in records)))
    return out


def _flipped(data: bytes, offset: int, n: int = 8) -> bytes:
    out = bytearray(data)
    for i in range(offset, offset + n):
        out[i] ^= 0xFF
    return bytes(out)


def _cases(work: Path, n: int) -> Iterator[tuple[str, Path, int]]:
    """(what happened, damaged file, messages still complete on disk)."""
    path = work / "intact.mcap"
    _write(path, n, chunk_size=512)
    data, chunks = path.read_bytes(), _chunks(path)
    yield "intact", path, n
    for share in (0.25, 0.5, 0.9):
        cut = int(len(data) * share)
        whole = sum(count for end, count in chunks if end <= cut)
        yield f"crash: file cut at {share:.0%}", _save(work, f"cut{share}", data[:cut]), whole
    end, count = chunks[len(chunks) // 2]
    start = chunks[len(chunks) // 2 - 1][0]
    yield ("bit rot: one chunk corrupt, summary intact",
           _save(work, "rot", _flipped(data, (start + end) // 2)), n - count)
    summary_start = int.from_bytes(data[-28:-20], "little")
    yield "bit rot: summary corrupt", _save(work, "summary", _flipped(data, summary_start + 12, 40)), n
    big = work / "one_chunk.mcap"
    _write(big, 10 * n, chunk_size=1 << 24)      # several lz4 blocks in one chunk
    (end, count), = _chunks(big)
    one = big.read_bytes()
    yield ("crash halfway through the one open chunk (lz4 blocks complete on disk)",
           _save(work, "open_chunk", one[:end // 2]), 0)


def _save(work: Path, name: str, data: bytes) -> Path:
    p = work / f"{name}.mcap"
    p.write_bytes(data)
    return p


def _count(messages: Callable[[], Iterator]) -> str:
    """Messages a reader returns before it stops, and the error it stops with."""
    got = 0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in messages():
                got += 1
    except Exception as exc:   # noqa: BLE001 - what each library raises is the measurement
        name = type(exc).__name__
        return f"{got} ({'struct.error' if name == 'error' else name})"
    return str(got)


def _rosbags(path: Path) -> Iterator:
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        yield from reader.messages()


def _mcap_seeking(path: Path) -> Iterator:
    with open(path, "rb") as fh:
        yield from SeekingReader(fh, validate_crcs=True).iter_messages()


def _mcap_stream(path: Path) -> Iterator:
    with open(path, "rb") as fh:
        yield from NonSeekingReader(fh, validate_crcs=True).iter_messages(log_time_order=False)   # file order


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=400, help="messages in the bag (default: 400)")
    args = ap.parse_args(argv)
    readers = {
        "probemde_core.wire.bag.read_bag": lambda p: read_bag(p),
        f"rosbags {version('rosbags')} AnyReader": _rosbags,
        f"mcap {version('mcap')} SeekingReader": _mcap_seeking,
        f"mcap {version('mcap')} NonSeekingReader (StreamReader)": _mcap_stream,
    }
    print(f"python -m bench.bag_libraries --messages {args.messages}")
    print("| damage | in chunks complete on disk | " + " | ".join(readers) + " |")
    print("|---|---:|" + "---:|" * len(readers))
    with tempfile.TemporaryDirectory() as tmp:
        for what, path, complete in _cases(Path(tmp), args.messages):
            cells = [_count(lambda read=read: read(path)) for read in readers.values()]
            print(f"| {what} | {complete} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
