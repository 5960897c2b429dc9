"""pytest plugin (entry point ``selfosc_sim``): the ``selfosc_sim`` fixture.

``selfosc_sim`` is a factory: call it with CLI arguments, get a started :class:`sim.testing.SimProcess`
(``.host``, ``.port``, ``.address``, ``.pid``); every process it started is stopped by PID at teardown.

    def test_heartbeat(selfosc_sim):
        sim = selfosc_sim("--profile", "falcon", "--speedup", "5")
        conn = mavutil.mavlink_connection(f"udpout:{sim.address}", source_system=255)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from sim.testing import SimProcess


@pytest.fixture
def selfosc_sim() -> Iterator[Callable[..., SimProcess]]:
    started: list[SimProcess] = []

    def start(*args: str) -> SimProcess:
        proc = SimProcess(list(args))
        started.append(proc)
        return proc.start()

    yield start
    for proc in started:
        proc.__exit__(None, None, None)
