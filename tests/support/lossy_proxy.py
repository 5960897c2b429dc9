"""A UDP proxy that loses, delays, jitters, duplicates and reorders datagrams, for fault tests on loopback.

Put it between the companion and the simulator::

    with LossyProxy(upstream=sim.address, loss=0.2, latency_s=0.15, jitter_s=0.03, seed=3) as proxy:
        run_cli("--connect", f"udpout:{proxy.address}", ...)

Each client (source address) that sends to the proxy gets its own upstream socket, the way a NAT does, so the
simulator sees one peer per client and answers it there. Both directions pass through the same impairments,
each datagram on its own: dropped with probability ``loss``, delivered after ``latency_s`` ± ``jitter_s``
(uniform; a jitter larger than the spacing reorders), and sent twice with probability ``duplicate``.
Counters tell a test what happened. Loopback only; stopped by :meth:`close` (or the ``with`` block).

A ``drop_filter(datagram, direction) -> bool`` drops chosen datagrams on top of the random loss (e.g. "the
first two neutral RC overrides"); it runs in the proxy's receive thread, and what it drops is counted in
``counters.filtered``.
"""

from __future__ import annotations

import heapq
import itertools
import random
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType

LOOPBACK = "127.0.0.1"


@dataclass
class ProxyCounters:
    """What the proxy did, per direction (``up`` = client → vehicle, ``down`` = vehicle → client)."""

    received: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    dropped: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    duplicated: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    delivered: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})
    filtered: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})


class LossyProxy:
    """Impaired UDP forwarding between clients on one port and one upstream address.

    Parameters
    ----------
    upstream : str
        ``HOST:PORT`` of the vehicle (simulator); loopback only.
    loss : float
        Probability that a datagram is dropped, each direction [0, 1).
    latency_s, jitter_s : float
        One-way delay [s] and the half-width of its uniform spread [s].
    duplicate : float
        Probability that a delivered datagram is delivered a second time (with its own delay).
    seed : int
        Seed of the random generator: the same seed gives the same sequence of decisions.
    drop_filter : callable, optional
        ``drop_filter(datagram, "up" | "down")`` → True drops that datagram (counted in ``filtered``).
    """

    def __init__(self, upstream: str, *, loss: float = 0.0, latency_s: float = 0.0, jitter_s: float = 0.0,
                 duplicate: float = 0.0, seed: int = 0,
                 drop_filter: Callable[[bytes, str], bool] | None = None) -> None:
        host, port = upstream.rsplit(":", 1)
        if host not in (LOOPBACK, "localhost"):
            raise ValueError(f"the proxy forwards to loopback only, got {upstream!r}")
        for name, p in (("loss", loss), ("duplicate", duplicate)):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {p!r}")
        if latency_s < 0 or jitter_s < 0 or jitter_s > latency_s:
            raise ValueError(f"need 0 <= jitter_s <= latency_s, got {latency_s!r} ± {jitter_s!r}")
        self.upstream = (LOOPBACK, int(port))
        self.loss, self.latency_s, self.jitter_s, self.duplicate = loss, latency_s, jitter_s, duplicate
        self.counters = ProxyCounters()
        self.drop_filter = drop_filter
        self._rng = random.Random(seed)
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._listen.bind((LOOPBACK, 0))
        self._clients: dict[tuple[str, int], socket.socket] = {}  # client address -> its upstream socket
        self._owner: dict[socket.socket, tuple[str, int]] = {}
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple[str, int], str]] = []
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._blackout_until = 0.0
        self._threads = [threading.Thread(target=self._receive, name="proxy-rx", daemon=True),
                         threading.Thread(target=self._deliver, name="proxy-tx", daemon=True)]
        for t in self._threads:
            t.start()

    @property
    def address(self) -> str:
        """``HOST:PORT`` clients send to."""
        host, port = self._listen.getsockname()
        return f"{host}:{port}"

    def blackout(self, duration_s: float) -> None:
        """Drop everything, both ways, for ``duration_s`` from now (a link outage)."""
        with self._lock:
            self._blackout_until = time.monotonic() + duration_s

    # -- internals -------------------------------------------------------------------------------------------
    def _schedule(self, sock: socket.socket, data: bytes, dest: tuple[str, int], direction: str) -> None:
        drop_filter = self.drop_filter
        filtered = drop_filter is not None and drop_filter(data, direction)
        with self._lock:
            self.counters.received[direction] += 1
            if filtered:
                self.counters.filtered[direction] += 1
                return
            now = time.monotonic()
            if now < self._blackout_until or self._rng.random() < self.loss:
                self.counters.dropped[direction] += 1
                return
            copies = 2 if self._rng.random() < self.duplicate else 1
            if copies == 2:
                self.counters.duplicated[direction] += 1
            for _ in range(copies):
                delay = self.latency_s + self._rng.uniform(-self.jitter_s, self.jitter_s)
                heapq.heappush(self._queue, (now + delay, next(self._seq), sock, data, dest, direction))
        self._wake.set()

    def _receive(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                socks = [self._listen, *self._owner]
            try:
                readable, _, _ = select.select(socks, [], [], 0.1)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            for sock in readable:
                try:
                    data, src = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._listen:
                    with self._lock:
                        up = self._clients.get(src)
                        if up is None:
                            up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                            up.bind((LOOPBACK, 0))
                            self._clients[src] = up
                            self._owner[up] = src
                    self._schedule(up, data, self.upstream, "up")
                else:
                    self._schedule(self._listen, data, self._owner[sock], "down")

    def _deliver(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                wait = self._queue[0][0] - time.monotonic() if self._queue else 0.1
                due = []
                while self._queue and self._queue[0][0] <= time.monotonic():
                    due.append(heapq.heappop(self._queue))
            for _, _, sock, data, dest, direction in due:
                try:
                    sock.sendto(data, dest)
                    with self._lock:
                        self.counters.delivered[direction] += 1
                except OSError:
                    pass
            if not due:
                self._wake.wait(timeout=max(0.0005, min(wait, 0.1)))
                self._wake.clear()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=2.0)
        for sock in [self._listen, *self._owner]:
            sock.close()

    def __enter__(self) -> LossyProxy:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
