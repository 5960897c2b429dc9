"""The shipped pytest plugin (entry point ``selfosc_sim``): registered once, and usable from a user's own project."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import sim.pytest_plugin

pytestmark = pytest.mark.integration  # the inner run starts the simulator

USER_TEST = '''
import os
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

def test_a_user_starts_the_simulator(selfosc_sim, tmp_path):
    sim = selfosc_sim("--profile", "falcon", lockstep=True, speedup=20, params_file=True)
    assert sim.host == "127.0.0.1" and sim.port > 0 and sim.address == f"127.0.0.1:{sim.port}"
    assert sim.args[sim.args.index("--params-file") + 1] == str(tmp_path / "sim-0.parm")
    conn = mavutil.mavlink_connection(f"udpout:{sim.address}", source_system=255, dialect="ardupilotmega")
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
    finally:
        conn.close()
'''


def test_the_plugin_is_registered_once_under_its_entry_point_name(pytestconfig: pytest.Config) -> None:
    manager = pytestconfig.pluginmanager
    assert manager.get_plugin("selfosc_sim") is sim.pytest_plugin
    assert manager.get_name(sim.pytest_plugin) == "selfosc_sim"


def test_a_project_of_its_own_gets_the_fixture_from_the_entry_point(tmp_path: Path) -> None:
    """No conftest, run elsewhere, with a folder named sim/ of its own that must not stand in for ours."""
    project = tmp_path / "project"
    (project / "sim").mkdir(parents=True)
    (project / "sim" / "__init__.py").write_text("raise SystemExit('the project folder sim/ was imported')\n")
    (project / "test_user.py").write_text(USER_TEST)
    pytest_script = Path(sys.executable).with_name("pytest")  # not python -m pytest: that puts cwd on the path
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run([str(pytest_script), "-q", "-p", "no:cacheprovider", "test_user.py"], cwd=project,
                         env=env, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "1 passed" in run.stdout
