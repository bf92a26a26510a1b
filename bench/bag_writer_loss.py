"""Why the recorder keeps its own MCAP writer rather than rosbags' rosbag2 Writer: what a recorder killed at any
moment of a recorded session would lose with each. A bag's messages are written again, in log time, with rosbags'
Writer (MCAP storage) and with ours flushing its chunk every ``--interval`` seconds of log time (what the recorder's
flusher does by wall time); a message survives a kill once the chunk that holds it was written out. For every
message's time as the kill time, the log time of the messages not yet written out is the loss.

    python -m bench.bag_writer_loss BAG --interval 0.5
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from probemde_core.wire.bag import bag_info, read_bag

from .bag_flush import write_again


def rosbags_written(src: Path, dst: Path) -> list[int]:
    """For each message of ``src`` in order, how many messages rosbags' Writer had written out (closed chunks) once
    it was added."""
    from rosbags.rosbag2 import Writer, storage_mcap
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    info = bag_info(src)
    closed, added, written_after = [0], [0], []
    original = storage_mcap.McapWriter.close_chunk

    def close_chunk(self):                      # a chunk goes to the file: every message added so far is out
        original(self)
        closed[0] = added[0]

    storage_mcap.McapWriter.close_chunk = close_chunk
    try:
        with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {t.name: w.add_connection(t.name, t.type_name, typestore=store) for t in info.topics.values()}
            for m in read_bag(src, info=info):
                added[0] += 1
                w.write(conns[m.topic], m.log_time_ns, bytes(m.data))
                written_after.append(closed[0])
    finally:
        storage_mcap.McapWriter.close_chunk = original
    return written_after


def loss_s(log_ns: np.ndarray, written_after: list[int]) -> np.ndarray:
    """Seconds of log time lost by a kill just after each message: from the first message not written out."""
    first_lost = np.minimum(np.asarray(written_after), len(log_ns) - 1)
    return (log_ns - log_ns[first_lost]) / 1e9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", type=Path, help="a recorded (e.g. session) bag")
    ap.add_argument("--interval", type=float, default=0.5, help="our flush interval [s] (default %(default)s)")
    args = ap.parse_args(argv)
    info = bag_info(args.bag)
    log_ns = np.array([m.log_time_ns for m in read_bag(args.bag, info=info)], dtype=np.int64)
    print(f"{args.bag}: {info.message_count} messages over {info.duration_ns / 1e9:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        rows = {"rosbags' rosbag2 Writer (MCAP)": rosbags_written(args.bag, Path(tmp) / "rosbags"),
                f"ours, flushed every {args.interval:g} s": write_again(args.bag, Path(tmp) / "ours.mcap",
                                                                        args.interval)}
    for name, written in rows.items():
        lost = loss_s(log_ns, written)
        never = int(np.sum(np.asarray(written) == 0))
        first = "nothing reaches the disk before the bag is closed" if never == len(log_ns) else \
            f"the first {never} messages' kills leave nothing on disk"
        print(f"{name}: a kill loses median {np.median(lost):.2f} s, at most {lost.max():.2f} s of messages; {first}")
    print(f"reproduce: python -m bench.bag_writer_loss {args.bag} --interval {args.interval:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
