"""The fault tests' lossy proxy does what it says: seeded loss, delay and duplication, both ways, per client."""

from __future__ import annotations

import contextlib
import socket
import time

from tests.support.lossy_proxy import LossyProxy


def _echo_server() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    return sock


def _pump(server: socket.socket, client: socket.socket, n: int, wait_s: float) -> list[bytes]:
    """Send ``n`` datagrams through the proxy; the server echoes each; return what came back."""
    port = client.getsockname()
    assert port
    got: list[bytes] = []
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            data, src = server.recvfrom(100)
            server.sendto(data, src)
        except TimeoutError:
            pass
        # drain the client completely: one read per loop would cap it at one per server timeout (50 ms)
        with contextlib.suppress(TimeoutError, BlockingIOError):
            while True:
                got.append(client.recv(100))
    return got


def test_loss_both_ways_is_seeded_and_counted() -> None:
    server = _echo_server()
    addr = f"127.0.0.1:{server.getsockname()[1]}"
    with LossyProxy(addr, loss=0.2, seed=1) as proxy:
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.setblocking(False)
        host, port = proxy.address.split(":")
        for i in range(200):
            client.sendto(f"{i}".encode(), (host, int(port)))
        got = _pump(server, client, 200, 1.0)
        c = proxy.counters
    # each direction loses about 20 %: 200 · 0.8 · 0.8 = 128 expected round trips (binomial, ±4σ ≈ 30)
    assert c.received["up"] == 200
    assert c.dropped["up"] + c.delivered["up"] == 200
    assert 98 <= len(got) <= 158
    assert len(got) <= c.delivered["down"] <= c.received["down"] - c.dropped["down"]


def test_latency_delays_delivery() -> None:
    server = _echo_server()
    addr = f"127.0.0.1:{server.getsockname()[1]}"
    with LossyProxy(addr, latency_s=0.15, jitter_s=0.0) as proxy:
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.settimeout(1.0)
        host, port = proxy.address.split(":")
        t0 = time.monotonic()
        client.sendto(b"x", (host, int(port)))
        server.settimeout(1.0)
        data, src = server.recvfrom(10)
        server.sendto(data, src)
        assert client.recv(10) == b"x"
        rtt = time.monotonic() - t0
    assert 0.29 <= rtt <= 0.6  # two one-way delays of 150 ms


def test_duplicates_are_delivered_twice() -> None:
    server = _echo_server()
    server.settimeout(0.3)
    addr = f"127.0.0.1:{server.getsockname()[1]}"
    with LossyProxy(addr, duplicate=0.999, seed=2) as proxy:
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = proxy.address.split(":")
        client.sendto(b"d", (host, int(port)))
        assert server.recvfrom(10)[0] == b"d"
        assert server.recvfrom(10)[0] == b"d"
