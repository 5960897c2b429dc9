"""The peers: the UDP addresses the vehicle answers on its one socket, ranked so that a flood of newcomers
cannot push out a GCS that keeps talking (see :class:`sim.endpoint.options.Peer`)."""

from __future__ import annotations

import logging
import socket
from collections.abc import Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.endpoint.options import Peer, SimOptions, Stats

log = logging.getLogger("sim.endpoint")


def new_parser() -> Any:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


class PeerTable:
    """Who gets telemetry: every peer (up to ``max_peers``), plus the ``--out`` address.

    Parameters
    ----------
    sock : socket.socket
        Bound UDP socket (non-blocking is set here).
    out_addr : (host, port) or None
        A GCS address to send to from the start (``--out``).
    options : SimOptions
    stats : Stats
    """

    def __init__(
        self, sock: socket.socket, out_addr: tuple[str, int] | None, options: SimOptions, stats: Stats
    ) -> None:
        self.sock = sock
        sock.setblocking(False)
        self.out_addr = out_addr
        self.opt = options
        self.stats = stats
        self.peers: dict[tuple[str, int], Peer] = {}
        self._checked = 0.0

    def get(self, addr: tuple[str, int]) -> Peer | None:
        return self.peers.get(addr)

    def write(self, buf: bytes) -> None:
        """File-like sink for pymavlink: sends each packed message to every live peer."""
        targets: Iterable[tuple[str, int]] = self.peers.keys()
        if self.out_addr is not None and self.out_addr not in self.peers:
            targets = [*self.peers.keys(), self.out_addr]
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                self.stats.add("send_errors")

    def admit(self, addr: tuple[str, int], rank: int, now: float) -> Peer | None:
        """Make ``addr`` a peer, if there is room: when all ``max_peers`` places are taken, the newcomer replaces
        the lowest-ranked, longest-silent peer that either ranks below it or was silent for ``peer_grace_s``;
        otherwise it is refused (its messages are still handled, it just gets no telemetry). So a flood from
        many source ports cannot push out a GCS that keeps talking."""
        if len(self.peers) >= self.opt.max_peers:
            victim: tuple[str, int] | None = None
            best: tuple[int, float] | None = None
            for a, p in self.peers.items():
                if p.rank < rank or now - p.last_seen > self.opt.peer_grace_s:
                    key = (p.rank, p.last_seen)
                    if best is None or key < best:
                        victim, best = a, key
            if victim is None:
                self.stats.add("peers_refused")
                return None
            del self.peers[victim]
            self.stats.add("peers_evicted")
            log.info("peer %s:%d replaced by %s:%d", *victim, *addr)
        peer = self.peers[addr] = Peer(new_parser(), now, rank)
        log.info("new peer %s:%d", *addr)
        return peer

    def greet(self, addr: tuple[str, int], buf: bytes) -> None:
        """A HEARTBEAT to one new peer only (a flood of newcomers must not multiply traffic to everyone)."""
        try:
            self.sock.sendto(buf, addr)
        except OSError:
            self.stats.add("send_errors")

    def forget_silent(self, now: float) -> None:
        """At most once a wall second: drop the peers silent for ``peer_timeout_s``."""
        if now - self._checked > 1.0:
            self._checked = now
            for a in [a for a, p in self.peers.items() if now - p.last_seen > self.opt.peer_timeout_s]:
                del self.peers[a]
