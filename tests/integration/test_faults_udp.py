"""Fault paths over real UDP (issue 4): every one ends with the override released, vehicle parameters
unchanged or restored, a clear message, a non-zero exit and the run record saved."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from sim.testing import SimProcess
from tests.integration.conftest import ROOT, Observer, run_cli
from tests.support.lossy_proxy import LossyProxy
from tests.support.param_droppers import ParamValueDropper

IPD_YAW = ["IPD_YAW_KI", "IPD_YAW_KP", "IPD_YAW_KD", "IPD_YAW_KNL", "IPD_YAW_RLIM", "IPD_YAW_FF"]
RELAY_PWM = (1300, 1700)  # C = 0.5 of full stick on RC 4 (FALCON yaw profile)


def watch_rc(obs: Observer) -> None:
    """Ask for RC_CHANNELS at 20 Hz so the observer sees overrides quickly."""
    obs.conn.mav.command_long_send(1, 1, 511, 0, 65, 50_000, 0, 0, 0, 0, 0)


def relay_active(obs: Observer, timeout_s: float = 30.0) -> None:
    obs.wait(lambda m: m.chan4_raw in RELAY_PWM, "RC_CHANNELS", timeout_s)


def released(obs: Observer, timeout_s: float = 10.0) -> None:
    obs.wait(lambda m: m.chan4_raw == 1500, "RC_CHANNELS", timeout_s)


def start_tune(sim: SimProcess, out: Path, *extra: str, profile: str = "falcon") -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{sim.address}", "--profile", profile,
           "tune-yaw", "--arm", "--quiet", "--out", str(out), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def records(out: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(out.glob("*.record.json"))]


@pytest.fixture
def falcon(start_sim: Callable[..., SimProcess], observer: Callable[[str], Observer]) -> tuple[SimProcess, Observer]:
    sim = start_sim("falcon")
    obs = observer(sim.address)
    watch_rc(obs)
    return sim, obs


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_interrupt_mid_relay(falcon: tuple[SimProcess, Observer], tmp_path: Path, signum: int) -> None:
    sim, obs = falcon
    before = {n: obs.read_param(n) for n in IPD_YAW}
    proc = start_tune(sim, tmp_path)
    try:
        relay_active(obs)
        os.kill(proc.pid, signum)
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted; RC override released" in stderr
    released(obs)
    assert {n: obs.read_param(n) for n in IPD_YAW} == before
    [record] = records(tmp_path)
    assert (record["outcome"], record["abort_reason"]) == ("aborted", "interrupted")
    assert len(record["time_s"]) > 50


def test_pilot_mode_change_mid_relay(falcon: tuple[SimProcess, Observer], tmp_path: Path) -> None:
    sim, obs = falcon
    proc = start_tune(sim, tmp_path)
    try:
        relay_active(obs)
        obs.set_mode(0)  # the pilot takes over in STABILIZE
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 1, stderr
    assert "experiment aborted (mode_changed)" in stderr and "the pilot has control" in stderr
    released(obs)
    assert obs.wait(lambda m: m.custom_mode == 0, "HEARTBEAT", 5.0)  # the pilot's mode is kept
    assert records(tmp_path)[0]["abort_reason"] == "mode_changed"


def test_link_lost_mid_relay(falcon: tuple[SimProcess, Observer], tmp_path: Path) -> None:
    sim, obs = falcon
    proc = start_tune(sim, tmp_path)
    try:
        relay_active(obs)
        os.kill(sim.pid, signal.SIGSTOP)  # the vehicle goes silent
        try:
            _, stderr = proc.communicate(timeout=30)
        finally:
            os.kill(sim.pid, signal.SIGCONT)
    finally:
        proc.kill()
    assert proc.returncode == 1, stderr
    assert "experiment aborted (link_lost)" in stderr
    assert records(tmp_path)[0]["abort_reason"] == "link_lost"
    released(obs)  # the override the companion could not release expires on the vehicle (RC_OVERRIDE_TIME)
    assert not list(tmp_path.glob("backup-*"))


def test_excursion_beyond_envelope(falcon: tuple[SimProcess, Observer], tmp_path: Path) -> None:
    sim, obs = falcon
    text = (ROOT / "params/vehicles/falcon.toml").read_text().replace("max_excursion_deg = 120.0",
                                                                       "max_excursion_deg = 12.0")
    profile = tmp_path / "falcon-tight.toml"
    profile.write_text(text)
    run = run_cli("--connect", f"udpout:{sim.address}", "--profile", str(profile), "tune-yaw", "--arm",
                  "--quiet", "--out", str(tmp_path))
    assert run.code == 1
    assert "experiment aborted (excursion)" in run.stderr and "more than the allowed 12.0°" in run.stderr
    released(obs)
    assert records(tmp_path)[0]["abort_reason"] == "excursion"


@pytest.fixture
def lossy(falcon: tuple[SimProcess, Observer]) -> Iterator[tuple[LossyProxy, ParamValueDropper]]:
    sim, _ = falcon
    # 8 = every attempt of one verified write (1 + 7 retries, MavlinkLink.write_param); the rollback's echo then
    # gets through.
    dropper = ParamValueDropper("IPD_YAW_KD", drops=8)
    with LossyProxy(sim.address, drop_filter=dropper) as proxy:
        yield proxy, dropper


def test_param_echo_lost_rolls_back(falcon: tuple[SimProcess, Observer],
                                    lossy: tuple[LossyProxy, ParamValueDropper], tmp_path: Path) -> None:
    _, obs = falcon
    proxy, dropper = lossy
    before = {n: obs.read_param(n) for n in IPD_YAW}
    run = run_cli("--connect", f"udpout:{proxy.address}", "--profile", "falcon", "tune-yaw", "--arm", "--quiet",
                  "--out", str(tmp_path))
    assert run.code == 1, run.stdout + run.stderr
    assert "IPD_YAW_KD" in run.stderr and "restored IPD_YAW_KI, IPD_YAW_KP, IPD_YAW_KD from the backup" in run.stderr
    assert dropper.dropped == 8
    assert {n: obs.read_param(n) for n in IPD_YAW} == before
    [backup] = tmp_path.glob("backup-*.parm")
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["written"] is False
    assert [r["outcome"] for r in records(tmp_path)] == ["complete", "complete"]
    assert backup.exists()
