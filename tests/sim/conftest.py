"""Fixtures for simulator tests: a started sim (the shipped ``selfosc_sim`` fixture: subprocess, port 0, stopped by
PID) and a raw pymavlink GCS."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from sim.pytest_plugin import SimFactory
from sim.testing import SimProcess


class Gcs:
    """A raw pymavlink GCS (sysid 255 unless told) that keeps sending its heartbeat while it waits."""

    def __init__(self, address: str, sysid: int = 255) -> None:
        self.conn: Any = mavutil.mavlink_connection(f"udpout:{address}", source_system=sysid,
                                                    source_component=190, dialect="ardupilotmega")
        self.mav = self.conn.mav
        self._hb = 0.0
        self.heartbeat()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(6, 8, 0, 0, 0)
        self._hb = time.monotonic()

    def recv(self, mtype: str | list[str] | None = None, timeout: float = 3.0,
             cond: Callable[[Any], bool] | None = None) -> Any:
        """Next message of ``mtype`` (satisfying ``cond``) or None after ``timeout`` wall seconds."""
        deadline = time.monotonic() + timeout
        while True:
            now = time.monotonic()
            if now - self._hb > 0.5:
                self.heartbeat()
            if now >= deadline:
                return None
            msg = self.conn.recv_match(type=mtype, blocking=True, timeout=min(0.1, deadline - now))
            if msg is not None and msg.get_type() != "BAD_DATA" and (cond is None or cond(msg)):
                return msg

    def drain(self, duration: float = 0.0) -> None:
        end = time.monotonic() + duration
        while True:
            while self.conn.recv_match(blocking=False) is not None:
                pass
            if time.monotonic() >= end:
                return
            time.sleep(0.01)

    def command(self, cmd: int, *params: float, timeout: float = 3.0) -> Any:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def set_param(self, name: str, value: float, ptype: int = 9, timeout: float = 3.0) -> Any:
        self.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name)

    def read_param(self, name: str, timeout: float = 3.0) -> Any:
        self.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", timeout, lambda m: m.param_id == name)

    def set_rate(self, msg_id: int, rate_hz: float) -> Any:
        return self.command(511, msg_id, 1e6 / rate_hz)

    def override(self, **chans: int) -> None:
        values = [65535] * 18
        for key, v in chans.items():
            values[int(key.removeprefix("ch")) - 1] = v
        self.mav.rc_channels_override_send(1, 1, *values)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def start_sim(selfosc_sim: SimFactory) -> SimFactory:
    """start_sim("--profile", "falcon", ...) -> started SimProcess: the shipped ``selfosc_sim`` fixture."""
    return selfosc_sim


@pytest.fixture
def gcs_factory() -> Iterator[Callable[..., Gcs]]:
    made: list[Gcs] = []

    def make(address: str, sysid: int = 255) -> Gcs:
        g = Gcs(address, sysid)
        made.append(g)
        return g

    yield make
    for g in made:
        g.close()


@pytest.fixture
def sim_gcs(start_sim: SimFactory, gcs_factory: Callable[..., Gcs]) -> tuple[SimProcess, Gcs]:
    """A FALCON sim at speedup 1 and a connected GCS that has seen the first heartbeat."""
    sim = start_sim("--profile", "falcon")
    gcs = gcs_factory(sim.address)
    assert gcs.recv("HEARTBEAT", 5) is not None
    return sim, gcs
