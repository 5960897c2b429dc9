"""pytest plugin (entry point ``selfosc_sim``): the ``selfosc_sim`` fixture, the one way tests start the simulator.

``selfosc_sim`` is a factory: call it with CLI arguments, get a started :class:`sim.testing.SimProcess`
(``.host``, ``.port``, ``.address`` from the READY line, ``.pid``); every process it started is stopped by PID at
teardown (SIGTERM, then SIGKILL after a grace period).

    def test_heartbeat(selfosc_sim):
        sim = selfosc_sim("--profile", "falcon", speedup=5)
        conn = mavutil.mavlink_connection(f"udpout:{sim.address}", source_system=255)

``selfosc_sim_module`` is the same factory for one simulator shared by the tests of a module.

Keywords for what tests usually want: ``lockstep=True`` (``--lockstep``), ``speedup=20`` (``--speedup 20``),
``params_file=True`` (a fresh parameter file in the test's ``tmp_path``, so nothing a test writes leaves it; or
give a path, e.g. to restart on the same file), ``ready_timeout_s``. An option also given in the arguments wins.

Registered once: by the entry point where the package is installed (editable or not); a checkout's own
``conftest.py`` registers this module only if the entry point did not (see ``tests/conftest.py``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Protocol

import pytest

from sim.testing import SimProcess


class SimFactory(Protocol):
    """The ``selfosc_sim`` fixture's type: start a simulator, get its handle."""

    def __call__(
        self,
        *args: str,
        lockstep: bool = False,
        speedup: float | None = None,
        params_file: bool | str | Path = False,
        ready_timeout_s: float = 15.0,
    ) -> SimProcess: ...


@contextmanager
def _sim_factory(folder: Path) -> Iterator[SimFactory]:
    """A factory whose parameter files go to ``folder``; every simulator it started is stopped at exit."""
    started: list[SimProcess] = []

    def start(
        *args: str,
        lockstep: bool = False,
        speedup: float | None = None,
        params_file: bool | str | Path = False,
        ready_timeout_s: float = 15.0,
    ) -> SimProcess:
        cli: list[str] = []  # the keywords first: an option also given in ``args`` wins (argparse: last wins)
        if lockstep:
            cli.append("--lockstep")
        if speedup is not None:
            cli += ["--speedup", f"{speedup:g}"]
        if params_file is True:
            params_file = folder / f"sim-{len(started)}.parm"
        if params_file:
            cli += ["--params-file", str(params_file)]
        proc = SimProcess([*cli, *args], ready_timeout_s=ready_timeout_s)
        started.append(proc)
        return proc.start()

    try:
        yield start
    finally:
        for proc in started:
            proc.__exit__(None, None, None)


@pytest.fixture
def selfosc_sim(tmp_path: Path) -> Iterator[SimFactory]:
    """Factory fixture: ``selfosc_sim(*cli_args, lockstep=, speedup=, params_file=)`` → started SimProcess;
    parameter files in the test's ``tmp_path``; stopped by PID when the test ends."""
    with _sim_factory(tmp_path) as start:
        yield start


@pytest.fixture(scope="module")
def selfosc_sim_module(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimFactory]:
    """The same factory for a simulator shared by the tests of one module (stopped after the last of them)."""
    with _sim_factory(tmp_path_factory.mktemp("selfosc-sim")) as start:
        yield start
