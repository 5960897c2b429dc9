"""The shipped pytest plugin (entry point ``selfosc_sim``): registered once, and usable from a user's own project."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

import sim.pytest_plugin
from sim.pytest_plugin import SimFactory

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


def run_user_project(tmp_path: Path, bin_dir: Path) -> None:
    """A user's project (no conftest, a folder named sim/ of its own that must not stand in for ours) runs a
    test with ``selfosc_sim`` using the pytest of ``bin_dir``."""
    project = tmp_path / "project"
    (project / "sim").mkdir(parents=True)
    (project / "sim" / "__init__.py").write_text("raise SystemExit('the project folder sim/ was imported')\n")
    (project / "test_user.py").write_text(USER_TEST)
    unset = ("PYTHONPATH", "SELFOSC_SIM_PROFILES", "PYTEST_DISABLE_PLUGIN_AUTOLOAD")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    # the pytest script, not python -m pytest: that would put the project folder first on the path
    run = subprocess.run([str(bin_dir / "pytest"), "-q", "-p", "no:cacheprovider", "test_user.py"], cwd=project,
                         env=env, capture_output=True, text=True, timeout=90)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "1 passed" in run.stdout


def test_a_project_of_its_own_gets_the_fixture_from_the_entry_point(tmp_path: Path) -> None:
    run_user_project(tmp_path, Path(sys.executable).parent)


@pytest.mark.slow
def test_the_fixture_from_a_non_editable_install(tmp_path: Path) -> None:
    from tests.integration.test_wheel import build_wheel

    wheel = build_wheel(tmp_path)
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    subprocess.run([str(env_dir / "bin" / "python"), "-m", "pip", "install", "-q", str(wheel), "pytest"], check=True,
                   timeout=300)
    run_user_project(tmp_path, env_dir / "bin")


def test_the_module_factory_starts_a_simulator_with_its_file_in_a_module_folder(
        selfosc_sim_module: SimFactory, tmp_path: Path) -> None:
    sim = selfosc_sim_module("--profile", "falcon", params_file=True)
    params_file = Path(sim.args[sim.args.index("--params-file") + 1])
    assert sim.port > 0 and params_file.name == "sim-0.parm" and tmp_path not in params_file.parents
