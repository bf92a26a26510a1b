"""The live view's ConnectionGate on loopback, against a real TCP echo server: bytes pass both ways, one client past
the cap gets HTTP 503 and a clean close, a slot frees when its client leaves (the view itself: test_foxglove.py)."""
import socket
import socketserver
import threading
import time

import pytest

from probemde_nodes.connection_gate import ConnectionGate


class Echo(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        while data := self.request.recv(65536):
            self.request.sendall(data)


@pytest.fixture
def gate():
    server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Echo)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    refused: list[str] = []
    left: list[int] = []
    g = ConnectionGate("127.0.0.1", 0, server.server_address[1], 2, lambda peer, n: refused.append(peer),
                       on_left=left.append)
    yield g, refused, left
    g.close()
    server.shutdown()
    server.server_close()


def connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    s.settimeout(10)
    return s


def wait_until(condition, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def test_the_gate_relays_caps_and_frees_a_slot(gate):
    g, refused, left = gate
    a, b = connect(g.port), connect(g.port)
    payload = bytes(range(256)) * 4096                 # 1 MiB each way, more than one read
    a.sendall(payload)
    got = b""
    while len(got) < len(payload):
        got += a.recv(1 << 20)
    assert got == payload
    assert wait_until(lambda: g.clients == 2)
    c = connect(g.port)                                # the third: refused with a reason, then closed
    c.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n\r\n")
    answer = b""
    while chunk := c.recv(4096):
        answer += chunk
    assert answer.startswith(b"HTTP/1.1 503 ") and b"max_clients" in answer, answer
    assert wait_until(lambda: len(refused) == 1), refused     # the gate's thread reports it after the close
    assert refused[0].startswith("127.0.0.1:")
    a.close()                                          # a leaves: its slot frees, a new client is served
    assert wait_until(lambda: g.clients == 1 and left == [1])
    d = connect(g.port)
    d.sendall(b"again")
    assert d.recv(16) == b"again"
    for s in (b, c, d):
        s.close()


def test_closing_the_gate_cuts_its_clients(gate):
    g, _, _ = gate
    a = connect(g.port)
    a.sendall(b"x")
    assert a.recv(1) == b"x"
    g.close()
    assert a.recv(1) == b""                            # the relay shut the connection down
    with pytest.raises(ConnectionRefusedError):                   # and no longer listens
        socket.create_connection(("127.0.0.1", g.port), timeout=5)
