"""`probemde bag repair`: turn a bag a killed recorder left (no summary, no metadata.yaml) or a damaged one into a
finished bag next to it, like `ros2 bag reindex` - without a ROS runtime and without touching the original."""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from probemde_core.wire.bag import BagInfo, bag_file_paths, bag_info, check_destination, recover_bag
from probemde_core.io_utils import write_json

from .common import add_json_option

SUFFIX = "_repaired"


def register(sub) -> None:
    """Add `probemde bag` and its action `repair` to the command line."""
    p = sub.add_parser("bag", help="bag tools: repair a bag a crash left unfinished or damaged",
                       description="Tools for rosbag2 MCAP bags, without a ROS runtime.")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    r = actions.add_parser(
        "repair", help="write a finished copy of an unfinished or damaged bag",
        description="Read a bag that a killed recorder left behind (an MCAP file without its summary, indexes "
                    "and footer, and/or a bag directory without metadata.yaml) or one that is damaged (corrupt "
                    "chunks, a corrupt summary, an unreadable metadata.yaml), and write every message that can "
                    "still be read into a new, finished bag directory: one MCAP file with summary, chunk indexes "
                    "and footer, plus a rosbag2 (Jazzy, version 9) metadata.yaml, with the original topics, types, "
                    "QoS profiles and message definitions. PATH itself is never changed. Prints where the copy "
                    "went, how many messages of which topics it holds, and what was lost. Exit 0 when a copy was "
                    "written, 2 (one error line) when nothing could be recovered or DST is not a new path outside "
                    "PATH.")
    r.add_argument("path", type=Path, metavar="PATH", help="the bag to repair: a bag directory or a .mcap file")
    r.add_argument("--out", type=Path, default=None, metavar="DST",
                   help=f"the new bag directory to write (default: PATH{SUFFIX} next to PATH; a name ending in "
                        ".mcap writes that single file without metadata.yaml); must be a new path outside PATH: no "
                        "existing file or directory (not even an empty one), no symbolic link")
    add_json_option(r)
    r.set_defaults(func=run_repair)


def default_destination(path: Path) -> Path:
    """PATH_repaired next to PATH (a .mcap file by its stem), so the input is left as it is."""
    p = path if path.name else path.resolve()
    stem = p.stem if p.suffix == ".mcap" else p.name
    return p.with_name(stem + SUFFIX)


def _remove(dst: Path) -> None:
    """Remove a half-written copy: the bag directory or .mcap file this command created (it did not exist before)."""
    if dst.is_dir() and not dst.is_symlink():
        shutil.rmtree(dst, ignore_errors=True)
    elif dst.is_file():
        dst.unlink()


def _report(src: Path, dst: Path, source: BagInfo, copy: BagInfo) -> dict:
    """Print what the copy holds and what was lost; the same as a JSON-friendly dict."""
    mcap, metadata = bag_file_paths(dst)
    written = f"{mcap}" + (f" and {metadata}" if metadata is not None else "")
    print(f"repaired bag '{src}' -> '{dst}' (written: {written}; '{src}' is unchanged)")
    print(f"recovered {copy.message_count} messages on {len(copy.topics)} topics, "
          f"{copy.duration_ns / 1e9:.3f} s:")
    for name, t in sorted(copy.topics.items()):
        print(f"  {name} ({t.type_name}): {t.message_count}")
    lost = [n for n in source.note.split(" | ") if n]
    for line in lost or ["nothing: the bag was complete"]:
        print(f"lost: {line}")
    return {"source": str(src), "repaired": str(dst), "files": [str(f) for f in (mcap, metadata) if f is not None],
            "message_count": copy.message_count, "source_message_count": source.message_count,
            "topics": {n: t.message_count for n, t in copy.topics.items()}, "lost": lost}


def run_repair(args: argparse.Namespace) -> int:
    """Write the repaired copy (removed again if that fails), then say what it holds and what was lost."""
    src: Path = args.path
    dst: Path = args.out or default_destination(src)
    check_destination(src, dst)         # before anything is written, so the cleanup below only meets our own files
    try:
        source = recover_bag(src, dst)
    except BaseException:      # an error or Ctrl-C: leave no half-written bag behind
        _remove(dst)
        raise
    doc = _report(src, dst, source, bag_info(dst))
    if args.json:
        write_json(args.json, doc)
    return 0
