"""Integration fixtures: the bundled simulator as a subprocess on 127.0.0.1:0, the CLI run for real over UDP."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from sim.pytest_plugin import SimFactory
from sim.testing import SimProcess

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def start_sim(selfosc_sim: SimFactory, tmp_path: Path) -> Callable[..., SimProcess]:
    """Factory: start_sim(profile, *extra) -> the simulator, lock-step at speedup 20, its parameter file
    ``sim-<profile>.parm`` in tmp_path (a restart of the same profile keeps its writes); stopped by PID."""

    def start(profile: str, *extra: str) -> SimProcess:
        return selfosc_sim("--profile", profile, *extra, lockstep=True, speedup=20,
                           params_file=tmp_path / f"sim-{profile}.parm")

    return start


@dataclass
class CliRun:
    code: int
    stdout: str
    stderr: str


def run_cli(*args: str, timeout_s: float = 240.0) -> CliRun:
    """Run ``python -m selfosc_mav ARGS`` as a user would; bounded in time."""
    proc = subprocess.run([sys.executable, "-m", "selfosc_mav", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=ROOT)
    return CliRun(proc.returncode, proc.stdout, proc.stderr)


class Observer:
    """A second ground station (raw pymavlink) that watches the vehicle and can act like a pilot."""

    def __init__(self, address: str, sysid: int = 254) -> None:
        self.conn: Any = mavutil.mavlink_connection(f"udpout:{address}", source_system=sysid, source_component=190,
                                                    dialect="ardupilotmega")
        self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        self._last_hb = time.monotonic()

    def recv(self, msg_type: str, timeout_s: float) -> Any:
        """The next ``msg_type`` within ``timeout_s`` (None if none), keeping our GCS heartbeat going at 2 Hz."""
        if time.monotonic() - self._last_hb > 0.5:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            self._last_hb = time.monotonic()
        return self.conn.recv_match(type=msg_type, blocking=True, timeout=timeout_s)

    def wait(self, predicate: Callable[[Any], bool], msg_type: str, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(msg_type, 0.2)
            if msg is not None and predicate(msg):
                return msg
        raise TimeoutError(f"no {msg_type} matching the condition within {timeout_s} s")

    def read_param(self, name: str, timeout_s: float = 5.0) -> float:
        """The vehicle's value now. The simulator sends every PARAM_VALUE (the companion's reads and echoes too)
        to all its peers, so what is buffered is dropped first: an old echo must not pass for the answer."""
        while self.conn.recv_match(blocking=False) is not None:
            pass
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            msg = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if msg is not None and msg.param_id == name:
                return float(msg.param_value)
        raise TimeoutError(f"no PARAM_VALUE for {name}")

    def set_mode(self, mode: int) -> None:
        self.conn.mav.command_long_send(1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def observer() -> Iterator[Callable[[str], Observer]]:
    made: list[Observer] = []

    def make(address: str) -> Observer:
        obs = Observer(address)
        made.append(obs)
        return obs

    yield make
    for obs in made:
        obs.close()
