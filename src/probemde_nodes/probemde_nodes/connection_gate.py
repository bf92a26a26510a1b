"""A TCP gate in front of a server on loopback: it relays at most ``max_clients`` connections at a time and answers
one past the cap with HTTP 503 and a close. The live view puts it before the Foxglove SDK's WebSocket server, which
has no connection limit; the relay also passes back-pressure on, so a client that stops reading stalls only its own
connection (the server then drops that client's oldest messages)."""
from __future__ import annotations

import socket
import threading
from typing import Callable

#: bytes a relay moves per read
CHUNK = 1 << 18
#: how long a refused client may take to send its request before the 503 goes out anyway [s]
REFUSE_READ_S = 0.5
#: how often the accepting thread looks whether the gate was closed [s]
ACCEPT_POLL_S = 0.2


class ConnectionGate:
    """Listen on (host, port) and relay each connection to 127.0.0.1:``target_port``, at most ``max_clients`` at
    once; ``on_refused(peer, max_clients)`` is called for each one refused, ``on_left(clients)`` after one left
    (with the number still connected). Both run on the gate's threads."""

    def __init__(self, host: str, port: int, target_port: int, max_clients: int,
                 on_refused: Callable[[str, int], None], on_left: Callable[[int], None] = lambda n: None) -> None:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        self.listener = socket.create_server((host, port), family=family, backlog=64)
        self.listener.settimeout(ACCEPT_POLL_S)
        self.port: int = self.listener.getsockname()[1]
        self.target_port, self.max_clients = target_port, max_clients
        self.on_refused, self.on_left = on_refused, on_left
        self.lock = threading.Lock()
        self.relays: set[_Relay] = set()
        self.closed = threading.Event()
        self.thread = threading.Thread(target=self._accept, name="connection_gate", daemon=True)
        self.thread.start()

    @property
    def clients(self) -> int:
        with self.lock:
            return len(self.relays)

    def _accept(self) -> None:
        while not self.closed.is_set():
            try:
                conn, peer = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return                                     # the listener was closed
            with self.lock:
                full = len(self.relays) >= self.max_clients
            if full:
                self._refuse(conn)
                self.on_refused(f"{peer[0]}:{peer[1]}", self.max_clients)
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=5.0)
                upstream.settimeout(None)
            except OSError:
                conn.close()
                continue
            relay = _Relay(conn, upstream, self._finished)
            with self.lock:
                self.relays.add(relay)
            relay.start()

    def _refuse(self, conn: socket.socket) -> None:
        """Read what the client sent (so the close is not a reset), answer 503 and close."""
        body = f"live view full: {self.max_clients} client(s) connected (parameter max_clients)\n".encode()
        try:
            conn.settimeout(REFUSE_READ_S)
            try:
                conn.recv(CHUNK)
            except TimeoutError:
                pass
            conn.sendall(b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain\r\nConnection: close\r\n"
                         + f"Content-Length: {len(body)}\r\n\r\n".encode() + body)
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            pass
        finally:
            conn.close()

    def _finished(self, relay: _Relay) -> None:
        with self.lock:
            self.relays.discard(relay)
            n = len(self.relays)
        self.on_left(n)

    def close(self) -> None:
        """Stop accepting and cut every relayed connection."""
        self.closed.set()
        self.listener.close()
        self.thread.join(timeout=2.0)
        with self.lock:
            relays = list(self.relays)
        for relay in relays:
            relay.cut()


class _Relay:
    """Two threads copying bytes between a client and the server; when either side ends, both sockets close."""

    def __init__(self, client: socket.socket, upstream: socket.socket, done: Callable[[_Relay], None]) -> None:
        self.client, self.upstream, self.done = client, upstream, done
        self.lock = threading.Lock()
        self.running = 2

    def start(self) -> None:
        for src, dst in ((self.client, self.upstream), (self.upstream, self.client)):
            threading.Thread(target=self._pump, args=(src, dst), name="connection_gate_relay", daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        buf = bytearray(CHUNK)
        view = memoryview(buf)
        try:
            while True:
                n = src.recv_into(buf)
                if not n:
                    break
                dst.sendall(view[:n])
        except OSError:
            pass
        self.cut()
        with self.lock:
            self.running -= 1
            last = self.running == 0
        if last:
            self.client.close()
            self.upstream.close()
            self.done(self)

    def cut(self) -> None:
        """Shut both sockets down, which wakes both threads (a blocked send or receive fails or ends)."""
        for sock in (self.client, self.upstream):
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
