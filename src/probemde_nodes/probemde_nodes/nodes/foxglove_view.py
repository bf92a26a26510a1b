"""Live view: serves every session topic over the Foxglove WebSocket protocol (foxglove-sdk; ``cdr`` channels
with ``ros2msg`` schemas, bound to localhost by default), plus /tf_static and /tf from the robot description and
joint states (a late client gets the latest of both) and /probemde/u_total (JSON) from the server's status, so
Foxglove shows a session as it runs.
config/foxglove/probemde.json is a layout for it (`probemde session --foxglove PORT`; README). The SDK's server
listens on loopback behind a ConnectionGate, which serves ``port`` to at most ``max_clients`` clients at a time;
each client's outgoing queue holds at most ``message_backlog`` messages (the oldest go first).
"""
from __future__ import annotations

import ctypes

import foxglove
from foxglove import Channel, Schema
from foxglove.websocket import ServerListener
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from probemde_core.wire.bag import message_definition
from probemde_core.wire.bag.tf import TF_STATIC_TOPIC, TF_TOPIC, TF_TYPE, TransformStream
from probemde_core.wire.contract import (COMPRESSED_IMAGE_TYPE, FOXGLOVE_VIEW, IMAGE_TYPE, MDE_SERVER, QOS_LATCHED,
                                     TOPIC_QOS, TOPIC_TYPES, TOPICS)
from probemde_core.errors import ProbeMDEError
from probemde_core.wire.messages import status_records

from ..connection_gate import ConnectionGate
from ..foxglove_layout import U_TOTAL_TOPIC
from ..node_util import OK, Diagnostics, Throttled, camera_reader_qos, declare, message_class, recording_qos, run_node
from ..transforms import transforms_for

U_TOTAL_SCHEMA = {"type": "object", "properties": {"u_total_m2": {"type": "number"},
                                                   "measurements": {"type": "integer"}}}


class FoxgloveView(Node):
    def __init__(self) -> None:
        super().__init__(FOXGLOVE_VIEW)
        port = declare(self, "port", 8765, "WebSocket port of the live view (0 = any free port, logged)", (0, 65535))
        host = declare(self, "host", "127.0.0.1", "address to bind; 0.0.0.0 serves other machines too")
        max_clients = declare(self, "max_clients", 8, "clients served at a time; one more is refused (HTTP 503)",
                              (1, 1024))
        backlog = declare(self, "message_backlog", 32, "messages queued per client; a client that does not read "
                          "loses the oldest", (8, 100000))
        self.warn = Throttled(self.get_logger().warning)
        self.fox_context = foxglove.Context()
        self.pending: set[str] = set()     # topics a client just subscribed to: resend the latched ones and /tf
        self.last: dict[str, bytes] = {}   # last message of each latched topic
        try:
            self.server = foxglove.start_server(name="probemde", host="127.0.0.1", port=0, context=self.fox_context,
                                                server_listener=_Resend(self.pending), message_backlog_size=backlog)
        except Exception as exc:           # the SDK raises its own error types
            raise ProbeMDEError(f"cannot start the Foxglove live view's server: {exc}") from None
        try:
            self.gate = ConnectionGate(host, port, self.server.port, max_clients, self.on_refused,
                                       on_left=lambda clients: release_freed_memory())
        except OSError as exc:             # port in use, bad address
            self.server.stop()
            raise ProbeMDEError(f"cannot serve the Foxglove live view on {host}:{port}: {exc.strerror or exc}") \
                from None

        def channel(topic: str, type_name: str):
            schema = Schema(name=type_name, encoding="ros2msg", data=message_definition(type_name).encode())
            return Channel(topic, message_encoding="cdr", schema=schema, context=self.fox_context)

        self.channels = {t: channel(t, n) for t, n in TOPIC_TYPES.items()}
        self.channels |= {t: channel(t, TF_TYPE) for t in (TF_TOPIC, TF_STATIC_TOPIC)}
        self.latched = {t for t, kind in TOPIC_QOS.items() if kind == QOS_LATCHED} | {TF_STATIC_TOPIC}
        self.u_total = Channel(U_TOTAL_TOPIC, schema=U_TOTAL_SCHEMA, context=self.fox_context)
        self.transforms = TransformStream()
        self.forwarded = 0
        for topic, type_name in TOPIC_TYPES.items():
            self.create_subscription(message_class(type_name), topic, lambda data, t=topic: self.forward(t, data),
                                     view_qos(topic), raw=True)
        self.create_timer(0.2, self.resend_latched)
        self.url = f"ws://{host}:{self.gate.port}"
        Diagnostics(self, lambda: (OK, f"serving {self.url} to {self.gate.clients} client(s): {self.forwarded} "
                                       "messages forwarded"))
        self.get_logger().info(f"Foxglove live view on {self.url} (open it in Foxglove: Open connection > "
                               "Foxglove WebSocket)")

    def on_refused(self, peer: str, max_clients: int) -> None:
        """A client past the cap (called from the gate's thread; rclpy's logger is thread-safe)."""
        self.warn(f"refused live-view client {peer}: {max_clients} client(s) already connected "
                             "(parameter max_clients)")

    def log(self, topic: str, data: bytes, now: int) -> None:
        self.channels[topic].log(data, log_time=now)
        if topic in self.latched:
            self.last[topic] = data

    def forward(self, topic: str, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        data = bytes(data)
        self.log(topic, data, now)
        self.forwarded += 1
        try:
            for tf_topic, tf_data in transforms_for(self.transforms, topic, data, now):
                self.log(tf_topic, tf_data, now)
            if topic == TOPICS["status"]:
                self.forward_u_total(data, now)
        except ProbeMDEError as exc:
            self.warn(f"cannot show {topic}: {exc}")

    def forward_u_total(self, data: bytes, now: int) -> None:
        msg = deserialize_message(data, message_class(TOPIC_TYPES[TOPICS["status"]]))
        for record in status_records(msg, lambda exc: None):
            if record.node == MDE_SERVER:
                self.u_total.log({"u_total_m2": record.u_total, "measurements": record.measurements}, log_time=now)

    def resend_latched(self) -> None:
        """What a late client missed of the latched topics (robot description, scene, status, tf_static), and of /tf
        the latest transform of every moving frame (the arms stand still after the loop: no /tf would come)."""
        while self.pending:
            topic = self.pending.pop()
            now = self.get_clock().now().nanoseconds
            data = self.transforms.current(now) if topic == TF_TOPIC else self.last.get(topic)
            if data is not None:
                self.channels[topic].log(data, log_time=now)

    def destroy_node(self) -> None:
        self.gate.close()
        self.server.stop()
        super().destroy_node()


def view_qos(topic: str):
    """The QoS the view reads ``topic`` with: images (camera, depth, variance ...) with the contract's short queue,
    as the view shows the newest and a deep queue would hold stale frames, and their memory, whenever it falls
    behind; every other topic with a deep one, so no small message is lost."""
    qos = camera_reader_qos(topic)
    return qos if TOPIC_TYPES[topic] in (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE) else recording_qos(qos)


class _Resend(ServerListener):
    """foxglove-sdk server listener: note latched channels a client subscribes to (the node resends them). The
    SDK calls every callback of the protocol; the base class gives the others (on_unsubscribe, ...) as no-ops."""

    def __init__(self, pending: set[str]) -> None:
        self.pending = pending

    def on_subscribe(self, client, channel) -> None:
        self.pending.add(channel.topic)


def release_freed_memory() -> None:
    """Hand freed heap pages back to the system (glibc keeps them for reuse, per thread arena), so the view's
    RSS falls back once a client and its queues are gone. A no-op where there is no glibc."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def main(args=None) -> int:
    return run_node(FoxgloveView, args)


if __name__ == "__main__":
    raise SystemExit(main())
