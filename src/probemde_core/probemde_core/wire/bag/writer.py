"""Write rosbag2-compatible MCAP bags from serialized (CDR) messages, without a ROS runtime.

Layout: a path ending in ``.mcap`` is written as that single file; any other path is a rosbag2
bag directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml`` (what ``ros2 bag record``
makes). Either way the MCAP file is self-describing (profile ``ros2``, ``ros2msg`` schemas,
``offered_qos_profiles``, a ``rosbag2`` metadata record), chunked, lz4-compressed and indexed,
so ``ros2 bag play``, Foxglove, rosbags and the ``mcap`` tools read it.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer

from ...io_utils import atomic_write
from .cdrsize import Layout, Unsupported, cdr_length, parse_definition
from .bag_errors import BagError
from .metadata import METADATA_FILE, BagMetadata, TopicRecord
from .msgdef import message_definition, normalize_type_name, type_description_hash
from .qos import QosProfile, as_profiles, qos_to_yaml

LIBRARY = "probemde-bag"
#: how often a writer hands what it holds to the operating system [s of wall time]: what a SIGKILL may lose
FLUSH_INTERVAL_S = 0.5
_COMPRESSION = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}


def bag_file_paths(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """(MCAP file, metadata.yaml or None) that a bag at ``path`` consists of."""
    p = Path(path)
    if p.suffix == ".mcap":
        return p, None
    return p / f"{p.name}_0.mcap", p / METADATA_FILE


class BagWriter:
    """Records serialized messages into a rosbag2-compatible MCAP bag; a context manager.

    ``add_message`` takes the CDR bytes rclpy produces (``serialize_message`` or a raw
    subscription). The bag is finalised by ``close()`` (idempotent), also when the ``with`` block
    ends by an exception or Ctrl-C. A background thread ends the chunk in progress and hands it to
    the operating system every ``flush_interval_s`` of wall time while messages are pending, so a
    killed process (SIGKILL) loses at most that much; ``read_bag`` and ``recover_bag`` read the
    rest of such a file. ``math.inf`` leaves flushing to ``flush()`` and the chunk size.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "lz4", chunk_size: int = 1 << 20,
                 flush_interval_s: float = FLUSH_INTERVAL_S, overwrite: bool = False,
                 default_qos: QosProfile | None = None) -> None:
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression '{compression}' (expected one of {', '.join(_COMPRESSION)})")
        if not float(flush_interval_s) > 0:
            raise BagError(f"flush interval must be positive, got {flush_interval_s}")
        self.path = Path(path)
        self.mcap_path, self.metadata_path = bag_file_paths(self.path)
        self._prepare_destination(overwrite)
        self._default_qos = default_qos or QosProfile()
        self._flush_interval_s = float(flush_interval_s)
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._layouts: dict[str, Layout | None] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, TopicRecord] = {}
        self._sequence: dict[int, int] = {}
        self._meta = BagMetadata(relative_path=self.mcap_path.name)
        self._closed = False
        self._pending = 0                   # messages added since the last flush
        self._flush_error: OSError | None = None
        self._stop_flushing = threading.Event()
        try:
            self._file: BinaryIO = open(self.mcap_path, "wb")
        except OSError as exc:
            raise BagError(f"cannot create bag file '{self.mcap_path}': {exc.strerror}") from None
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        except Exception as exc:  # mcap raises UnsupportedCompressionError when lz4/zstandard is missing
            self._file.close()
            raise BagError(f"cannot write {compression}-compressed MCAP: {exc}") from None
        self._writer.start(profile="ros2", library=LIBRARY)
        # rosbag2 reads QoS by this record's metadata version; write one now so even a file cut
        # short by a crash declares version 9 (policy names), and the final one at close.
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self._meta.dump()})
        if math.isfinite(self._flush_interval_s):
            threading.Thread(target=self._flush_periodically, name="bag-flush", daemon=True).start()

    def _flush_periodically(self) -> None:
        """The flusher thread: every ``flush_interval_s``, write what was added since the last flush."""
        while not self._stop_flushing.wait(self._flush_interval_s):
            with self._lock:
                if self._closed:
                    return
                if self._pending:
                    try:
                        self._flush_locked()
                    except OSError as exc:      # e.g. disk full: the next add_message says so
                        self._flush_error = exc
                        return

    def _prepare_destination(self, overwrite: bool) -> None:
        targets = [self.mcap_path] + ([self.metadata_path] if self.metadata_path else [])
        if self.metadata_path is not None:
            if self.path.exists() and not self.path.is_dir():
                raise BagError(f"bag path '{self.path}' exists and is not a directory")
            if self.path.is_dir() and any(self.path.iterdir()) and not overwrite:
                raise BagError(f"bag directory '{self.path}' already exists and is not empty "
                               "(choose another name or allow overwriting)")
        elif self.mcap_path.exists() and not overwrite:
            raise BagError(f"bag file '{self.mcap_path}' already exists (choose another name or allow overwriting)")
        try:
            self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
            for t in targets:
                if t.exists():
                    t.unlink()
        except OSError as exc:
            raise BagError(f"cannot prepare bag '{self.path}': {exc.strerror}") from None

    # -- topics and messages -------------------------------------------------------------------

    def add_topic(self, topic: str, type_name: str, qos: Any = None, definition: str | None = None,
                  type_hash: str | None = None) -> None:
        """Declare a topic (its type, offered QoS profiles, and optionally the ros2msg text).

        ``qos`` is one profile or a list (QosProfile, rclpy QoSProfile, rosbag2 dict or YAML);
        without it the writer's default profile is recorded. Without ``definition`` the text is
        built from the installed ``.msg`` files, and ``type_hash`` (RIHS01) read from the package.
        Declaring a topic again with the same type is a no-op.
        """
        with self._lock:
            self._check_open()
            self._add_topic_locked(topic, type_name, qos, definition, type_hash)

    def has_topic(self, topic: str) -> bool:
        """Whether ``topic`` is declared (its type and offered QoS are then fixed)."""
        with self._lock:
            return topic in self._topics

    def _add_topic_locked(self, topic: str, type_name: str, qos: Any, definition: str | None,
                          type_hash: str | None = None) -> int:
        full_type = normalize_type_name(type_name)
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise BagError(f"topic name {topic!r} must be an absolute ROS name like '/camera/image_raw'")
        known = self._topics.get(topic)
        if known is not None:
            if known.type_name != full_type:
                raise BagError(f"topic '{topic}' is recorded as {known.type_name}, cannot add {full_type} to it")
            return self._channels[topic]
        schema_id = self._schemas.get(full_type)
        if schema_id is None:
            text = definition if definition is not None else message_definition(full_type)
            try:
                layout = parse_definition(text, full_type)
            except BagError:
                if definition is None:
                    raise
                layout = None            # a caller's definition we cannot walk: store messages as given
            schema_id = self._writer.register_schema(full_type, "ros2msg", text.encode("utf-8"))
            self._schemas[full_type] = schema_id
            self._layouts[full_type] = layout
        profiles = as_profiles(qos) or [self._default_qos]
        if type_hash is None:
            type_hash = type_description_hash(full_type) if definition is None else ""
        channel_id = self._writer.register_channel(
            topic, "cdr", schema_id,
            {"offered_qos_profiles": qos_to_yaml(profiles), "topic_type_hash": type_hash})
        self._channels[topic] = channel_id
        self._topics[topic] = TopicRecord(topic, full_type, profiles, type_hash)
        self._sequence[channel_id] = 0
        return channel_id

    def add_message(self, topic: str, type_name: str, data: bytes, log_time_ns: int,
                    publish_time_ns: int | None = None, qos: Any = None) -> None:
        """Append one serialized message; ``log_time_ns`` is the receive time, ``publish_time_ns`` the send time."""
        if isinstance(data, (bytearray, memoryview)):
            data = bytes(data)
        if not isinstance(data, bytes):
            raise BagError(f"message on '{topic}' must be serialized CDR bytes "
                           f"(rclpy.serialization.serialize_message), got {type(data).__name__}")
        if len(data) < 4 or data[0] != 0:
            raise BagError(f"message on '{topic}' is not CDR data (no CDR encapsulation header)")
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise BagError(f"message on '{topic}' has a negative timestamp")
        with self._lock:
            self._check_open()
            channel_id = self._channels.get(topic)
            if channel_id is None or self._topics[topic].type_name != normalize_type_name(type_name):
                channel_id = self._add_topic_locked(topic, type_name, qos, None)
            data = self._exact(topic, data)
            self._sequence[channel_id] += 1
            self._writer.add_message(channel_id, log_time_ns, data, publish_time_ns,
                                     sequence=self._sequence[channel_id] & 0xFFFFFFFF)
            self._count(topic, log_time_ns)
            self._pending += 1

    def _exact(self, topic: str, data: bytes) -> bytes:
        """The message cut to the length its type occupies (serialize_message pads with junk bytes)."""
        type_name = self._topics[topic].type_name
        layout = self._layouts.get(type_name)
        if layout is None:
            return data
        try:
            end = cdr_length(layout, type_name, data)
        except Unsupported:
            return data
        except ValueError:
            raise BagError(f"message on '{topic}' is not a valid {type_name}: {len(data)} bytes are too few "
                           "for its fields") from None
        return data[:end]

    def _count(self, topic: str, log_time_ns: int) -> None:
        meta = self._meta
        meta.start_ns = log_time_ns if meta.message_count == 0 else min(meta.start_ns, log_time_ns)
        meta.end_ns = max(meta.end_ns, log_time_ns)
        meta.message_count += 1
        self._topics[topic].message_count += 1

    def flush(self) -> None:
        """Write the chunk in progress to disk now (it then survives a crash)."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def _flush_locked(self) -> None:
        self._writer.flush()
        self._pending = 0

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._meta.message_count

    @property
    def closed(self) -> bool:
        """True once the bag is finalised."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag '{self.path}' is already closed")
        if self._flush_error is not None:
            raise BagError(f"cannot write bag file '{self.mcap_path}': {self._flush_error.strerror}")

    # -- finalising ----------------------------------------------------------------------------

    def close(self) -> None:
        """Finalise the bag: last chunk, indexes, statistics, summary, metadata.yaml. Safe to call twice."""
        self._stop_flushing.set()
        with _sigint_deferred(), self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._meta.topics = list(self._topics.values())
                self._writer.add_metadata("rosbag2", {"serialized_metadata": self._meta.dump()})
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()
            if self.metadata_path is not None:
                text = self._meta.dump_file()
                atomic_write(self.metadata_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


@contextlib.contextmanager
def _sigint_deferred():
    """Hold back Ctrl-C while the bag is finalised (main thread only); re-raise it afterwards.

    Not done inside an rclpy process: rclpy installs its own C-level SIGINT handler, which a
    Python-level swap would silently replace.
    """
    if (threading.current_thread() is not threading.main_thread() or "rclpy" in sys.modules
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    caught: list[int] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    except (ValueError, OSError):   # not allowed here (e.g. embedded interpreter)
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt
