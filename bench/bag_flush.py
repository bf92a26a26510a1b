"""What flushing a bag by time costs: a recorded bag's messages written again, with the chunk in progress ended at
every ``--interval`` seconds of their log time (what the recorder's flusher does by wall time) and by chunk size
alone, and the two files' size, chunk count and write time compared.

    python -m bench.bag_flush BAG --interval 0.5
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from probemde_core.wire.bag import BagWriter, bag_info, read_bag


def write_again(src: Path, dst: Path, interval_s: float) -> list[int]:
    """Write ``src``'s messages to ``dst`` with our writer, its chunk ended every ``interval_s`` of log time; for each
    message in order, how many messages were written out (in ended chunks) once it was added."""
    info = bag_info(src)
    messages = list(read_bag(src, info=info))
    written_after, out = [], 0
    with BagWriter(dst, flush_interval_s=math.inf) as w:
        for t in info.topics.values():
            w.add_topic(t.name, t.type_name, list(t.qos) or None, definition=t.definition or None,
                        type_hash=t.type_hash)
        last = messages[0].log_time_ns if messages else 0
        for i, m in enumerate(messages):
            if m.log_time_ns - last >= interval_s * 1e9:
                w.flush()
                out, last = i, m.log_time_ns
            w.add_message(m.topic, m.type_name, m.data, m.log_time_ns)
            written_after.append(out)
    return written_after


def rewrite(src: Path, dst: Path, interval_s: float) -> tuple[int, int, float]:
    """(bytes, chunks, seconds to write) of ``src`` written to ``dst``, flushed every ``interval_s`` of log time."""
    start = time.perf_counter()
    write_again(src, dst, interval_s)
    seconds = time.perf_counter() - start
    with open(dst, "rb") as fh:
        chunks = len(make_reader(fh).get_summary().chunk_indexes)
    return dst.stat().st_size, chunks, seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", type=Path, help="a recorded (e.g. session) bag")
    ap.add_argument("--interval", type=float, default=0.5, help="flush interval [s] (default %(default)s)")
    args = ap.parse_args(argv)
    info = bag_info(args.bag)
    print(f"{args.bag}: {info.message_count} messages over {info.duration_ns / 1e9:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        rows = {"by size alone (1 MiB chunks)": rewrite(args.bag, Path(tmp) / "size.mcap", math.inf),
                f"flushed every {args.interval:g} s": rewrite(args.bag, Path(tmp) / "time.mcap", args.interval)}
    for name, (size, chunks, seconds) in rows.items():
        print(f"{name}: {size / 1e6:.2f} MB in {chunks} chunks, written in {seconds:.2f} s")
    (base, _, t0), (flushed, _, t1) = rows.values()
    print(f"cost: {100 * (flushed / base - 1):+.1f} % file size, {t1 - t0:+.2f} s write time; reproduce: "
          f"python -m bench.bag_flush {args.bag} --interval {args.interval:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
