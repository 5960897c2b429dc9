"""A non-editable install carries the bundled profiles and parameter files (issue 11, packaging).

The default run builds the wheel from the checkout and looks inside it (seconds); ``-m slow`` also installs it
into a fresh virtual environment and, from there, runs ``selfosc-sim --profile falcon`` and a full
``selfosc-mav tune-yaw --verify`` against it — what a user of ``pip install selfosc-mav`` does.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from tests.integration.conftest import ROOT

BUNDLED = ["selfosc_params/vehicles/falcon.toml", "selfosc_params/vehicles/videoray.toml",
           "selfosc_params/vehicles/bluerov2_heavy.toml", "selfosc_params/sim/falcon.toml",
           "selfosc_params/sim/videoray.toml", "selfosc_params/sim/bluerov2_heavy.toml",
           "selfosc_params/sim-defaults.parm"]


def build_wheel(out: Path) -> Path:
    """``pip wheel --no-deps`` of a copy of the checkout's files as git sees them (no .venv, no build leftovers)."""
    src = out / "src"
    listing = ["git", "ls-files", "--cached", "--others", "--exclude-standard"]
    files = subprocess.run(listing, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(src),
                    "-w", str(out / "dist")], check=True, capture_output=True, timeout=120)
    [wheel] = (out / "dist").glob("*.whl")
    return wheel


def test_the_wheel_carries_the_bundled_profiles(tmp_path: Path) -> None:
    names = set(zipfile.ZipFile(build_wheel(tmp_path)).namelist())
    assert set(BUNDLED) <= names
    # every module of both packages, so a new subpackage missing from pyproject's explicit list is caught here
    listing = ["git", "ls-files", "--cached", "--others", "--exclude-standard", "selfosc_mav", "sim"]
    sources = subprocess.run(listing, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    modules = {name for name in sources if name.endswith(".py")}
    assert modules and "sim/endpoint/dispatch.py" in modules
    assert sorted(modules - names) == []


@pytest.mark.slow
def test_a_fresh_install_of_the_wheel_simulates_and_tunes(tmp_path: Path) -> None:
    wheel = build_wheel(tmp_path)
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    bin_dir = env_dir / "bin"
    subprocess.run([str(bin_dir / "python"), "-m", "pip", "install", "-q", str(wheel)], check=True, timeout=300)
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SELFOSC_SIM_PROFILES")}
    # run from an empty folder: nothing of the checkout may be on the path
    work = tmp_path / "elsewhere"
    work.mkdir()
    proc = subprocess.Popen([str(bin_dir / "selfosc-sim"), "--profile", "falcon", "--listen", "127.0.0.1:0",
                             "--lockstep", "--speedup", "20"], cwd=work, env=clean, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        ready = proc.stdout.readline().strip()
        assert ready.startswith("READY udp:"), proc.stderr.read() if proc.stderr else ready
        address = ready.removeprefix("READY udp:")
        run = subprocess.run([str(bin_dir / "selfosc-mav"), "--connect", f"udpout:{address}", "--profile", "falcon",
                              "tune-yaw", "--arm", "--verify", "--quiet", "--out", str(work / "runs")],
                             cwd=work, env=clean, capture_output=True, text=True, timeout=240)
        assert run.returncode == 0, run.stdout + run.stderr
        assert "read back equal" in run.stdout and "(pass" in run.stdout
    finally:
        proc.terminate()  # the simulator we started, by its PID
        proc.wait(timeout=10)
