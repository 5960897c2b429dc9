"""Issue 10 over real UDP against the simulator: the verification step yields to the pilot, a step that cannot
fit the envelope is refused before anything moves, the dialect is detected through a lossy link, a lost
read-back answer restores the backup ("no answer", never "no such parameter"), and a rejected design leaves no
tuned parameter file."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.transaction import resolve_dialect
from sim.testing import SimProcess
from tests.integration.conftest import ROOT, Observer, run_cli
from tests.support.lossy_proxy import LossyProxy
from tests.support.param_droppers import ParamValueDropper
from tests.support.peers import PeerParam, ScriptedVehicle, default_params
from tests.support.pilot_trigger import PilotAtVehicleTime

IPD_YAW = ["IPD_YAW_KI", "IPD_YAW_KP", "IPD_YAW_KD", "IPD_YAW_KNL", "IPD_YAW_RLIM", "IPD_YAW_FF"]
MODE_ALT_HOLD, MODE_MANUAL = 2, 19


def one_experiment_profile(tmp_path: Path) -> Path:
    """FALCON with one yaw relay experiment of at most 3 analysed cycles: a short run (the model is then linear,
    paper §4: one experiment cannot decide)."""
    text = (ROOT / "params/vehicles/falcon.toml").read_text()
    text = text.replace("""experiments = [
  { hysteresis = 10.0, amplitude_physical = 300.0 },
  { hysteresis = 20.0, amplitude_physical = 300.0 },
]""", """max_cycles = 3
experiments = [
  { hysteresis = 10.0, amplitude_physical = 300.0 },
]""")
    assert "max_cycles = 3" in text
    path = tmp_path / "falcon-short.toml"
    path.write_text(text)
    return path


def tune_cmd(address: str, profile: Path, out: Path, *extra: str, command: str = "tune-yaw") -> list[str]:
    return [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{address}", "--profile", str(profile),
            command, "--arm", "--quiet", "--out", str(out), *extra]


def heartbeat_modes(obs: Observer, proc: subprocess.Popen[str], timeout_s: float = 100.0) -> list[int]:
    """Every HEARTBEAT custom_mode the observer sees until ``proc`` exits (bounded: ``timeout_s``, inside pytest's
    150 s, so a companion that hangs fails here with what it printed, not with pytest's timeout)."""
    modes: list[int] = []
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None:
        if time.monotonic() >= deadline:
            proc.kill()
            _, stderr = proc.communicate(timeout=10)
            raise AssertionError(f"the companion did not end within {timeout_s:g} s; it said:\n{stderr}")
        msg = obs.recv("HEARTBEAT", 0.05)
        if msg is not None and msg.get_srcSystem() == 1:
            modes.append(int(msg.custom_mode))
    while (msg := obs.conn.recv_match(type="HEARTBEAT", blocking=False)) is not None:  # what is still buffered
        if msg.get_srcSystem() == 1:
            modes.append(int(msg.custom_mode))
    return modes


def params_now(obs: Observer, names: list[str]) -> dict[str, float]:
    """The vehicle's values now (Observer.read_param drops stale buffered PARAM_VALUEs first)."""
    return {n: obs.read_param(n) for n in names}


def entries(modes: list[int], mode: int) -> int:
    return sum(1 for prev, cur in zip([-1, *modes], modes, strict=False) if cur == mode and prev != mode)


# The pilot acts 4 s of vehicle time after the companion asks for ALT_HOLD (2 s of settling, then the 8 s step of
# ω0 1.5 rad/s), at a frame of the lock-stepped step, whatever the host's speed (tests/support/pilot_trigger.py):
# a pilot on the wall clock landed after the step (it passes in about a wall second) or before the companion's
# ALT_HOLD request was confirmed.
# Disarming is the same guard as a mode change (both come in the HEARTBEAT) and is covered on the FakeLink in
# tests/unit/test_tune_pipeline.py: over UDP it stays with -m slow (a whole tune each, about 20 s).
@pytest.mark.timeout(150)  # heartbeat_modes gives up at 100 s with what the companion said
@pytest.mark.parametrize("pilot", ["manual", pytest.param("disarm", marks=pytest.mark.slow), "stick"])
def test_pilot_takes_over_during_the_verification_step(start_sim: Callable[..., SimProcess],
                                                       observer: Callable[[str], Observer], tmp_path: Path,
                                                       pilot: str) -> None:
    sim = start_sim("falcon")
    obs = observer(sim.address)
    before = {n: obs.read_param(n) for n in IPD_YAW}
    # the pilot's own ground station: 254 for a mode change or a disarm, a joystick on the GCS id (255, as
    # QGroundControl) for the stick
    hand = Observer(sim.address, sysid=255 if pilot == "stick" else 254)
    if pilot == "manual":
        act: Callable[[], None] = lambda: hand.set_mode(MODE_MANUAL)  # noqa: E731
    elif pilot == "disarm":
        act = lambda: hand.conn.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)  # noqa: E731
    else:
        # MANUAL_CONTROL r = 500 is RC 4 = 1600 µs in ArduSub (1500 + 0.4·g·r, g = 0.5; reference §3.3), which the
        # RC_CHANNELS echo shows; sent three times, as a joystick repeats
        act = lambda: [hand.conn.mav.manual_control_send(1, 0, 0, 500, 500, 0) for _ in range(3)]  # noqa: E731
    trigger = PilotAtVehicleTime(MODE_ALT_HOLD, 4.0, act)
    proxy = LossyProxy(sim.address, drop_filter=trigger)
    proc = subprocess.Popen(tune_cmd(proxy.address, one_experiment_profile(tmp_path), tmp_path, "--verify"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        modes = heartbeat_modes(obs, proc)
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
        proxy.close()
        hand.close()
    assert trigger.requested_ms is not None, stderr  # the verification step began (ALT_HOLD asked for)
    assert trigger.acted_ms is not None, stderr  # the pilot acted inside it
    assert proc.returncode == 1, stderr
    reason = {"manual": "mode_changed", "disarm": "disarmed", "stick": "pilot"}[pilot]
    assert f"({reason})" in stderr and "verification step" in stderr, stderr
    assert "the previous gains were restored" in stderr, stderr
    assert entries(modes, MODE_ALT_HOLD) == 1, modes  # no second (baseline) step
    if pilot == "stick":
        assert "RC 4 reads 1600 µs" in stderr
        assert modes[-1] == MODE_ALT_HOLD  # the pilot flies in ALT_HOLD: no mode change over theirs
    elif pilot == "manual":
        assert modes[-1] == MODE_MANUAL  # theirs stays: no ALT_HOLD over it
    assert params_now(obs, IPD_YAW) == before  # the unverified gains were put back
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["written"] is False and report["verification"] is None
    assert any(f"verification step aborted ({reason})" in n for n in report["notes"])


def test_verify_step_beyond_the_envelope_is_refused_before_any_motion(start_sim: Callable[..., SimProcess],
                                                                      observer: Callable[[str], Observer],
                                                                      tmp_path: Path) -> None:
    sim = start_sim("falcon")
    obs = observer(sim.address)
    before = {n: obs.read_param(n) for n in ("IPD_Z_KI", "IPD_Z_KP")}
    out = tmp_path / "out"
    # FALCON heave envelope [1, 30] m (params/vehicles/falcon.toml): a 40 m step took the vehicle to 70.6 m.
    run = run_cli("--connect", f"udpout:{sim.address}", "--profile", "falcon", "tune-depth", "--arm", "--quiet",
                  "--verify", "--verify-step", "40", "--out", str(out), timeout_s=60)
    assert run.code == 2, run.stderr
    assert "--verify-step" in run.stderr and "40" in run.stderr
    hb = obs.wait(lambda m: m.get_srcSystem() == 1, "HEARTBEAT", 5.0)
    assert not hb.base_mode & 128 and hb.custom_mode == MODE_MANUAL  # never armed, never left MANUAL
    assert not out.exists() or not any(out.iterdir())  # no record, no backup, no report
    assert params_now(obs, list(before)) == before


@pytest.fixture
def read_back_proxy(start_sim: Callable[..., SimProcess]) -> Iterator[Callable[[int | None], Any]]:
    """A simulator behind a proxy that loses ``drops`` answers to reads of IPD_YAW_KD once it was written (not
    the PARAM_SET echoes); returns (sim, proxy, dropper)."""
    made: list[LossyProxy] = []

    def make(drops: int | None) -> tuple[SimProcess, LossyProxy, ParamValueDropper]:
        sim = start_sim("falcon")
        dropper = ParamValueDropper("IPD_YAW_KD", drops, which="read")
        proxy = LossyProxy(sim.address, drop_filter=dropper)
        made.append(proxy)
        return sim, proxy, dropper

    yield make
    for proxy in made:
        proxy.close()


def test_read_back_without_answer_restores_the_backup(read_back_proxy: Callable[[int | None], Any],
                                                      observer: Callable[[str], Observer], tmp_path: Path) -> None:
    sim, proxy, dropper = read_back_proxy(None)
    obs = observer(sim.address)
    before = {n: obs.read_param(n) for n in IPD_YAW}
    run = run_cli("--connect", f"udpout:{proxy.address}", "--profile", str(one_experiment_profile(tmp_path)),
                  "tune-yaw", "--arm", "--quiet", "--out", str(tmp_path), timeout_s=120)
    assert run.code == 1, run.stdout + run.stderr
    assert "read-back got no answer" in run.stderr and "IPD_YAW_KD: no answer" in run.stderr, run.stderr
    assert "has no parameter" not in run.stderr
    assert "the previous gains were restored" in run.stderr
    assert dropper.dropped >= 4  # every read-back request of IPD_YAW_KD within the 10 s deadline went unanswered
    assert params_now(obs, IPD_YAW) == before
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["written"] is False and report["verified"] is False


@pytest.mark.slow  # the FakeLink twin in tests/unit/test_tune_pipeline.py runs by default
def test_one_lost_read_back_answer_changes_nothing(read_back_proxy: Callable[[int | None], Any],
                                                   observer: Callable[[str], Observer], tmp_path: Path) -> None:
    sim, proxy, dropper = read_back_proxy(1)
    obs = observer(sim.address)
    run = run_cli("--connect", f"udpout:{proxy.address}", "--profile", str(one_experiment_profile(tmp_path)),
                  "tune-yaw", "--arm", "--quiet", "--out", str(tmp_path), timeout_s=120)
    assert run.code == 0, run.stdout + run.stderr
    assert dropper.dropped == 1
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["written"] and report["verified"]
    assert params_now(obs, IPD_YAW) == pytest.approx(report["params_written"], rel=1e-6)


def test_rejected_design_leaves_no_tuned_parameter_file(start_sim: Callable[..., SimProcess],
                                                        tmp_path: Path) -> None:
    sim = start_sim("falcon")
    # Condition (23) for FALCON yaw: 3.78 < 17.84 at ω0 = 1.5 rad/s, about 2.4 at 0.2 (paper §4.1): rejected.
    run = run_cli("--connect", f"udpout:{sim.address}", "--profile", str(one_experiment_profile(tmp_path)),
                  "tune-yaw", "--arm", "--quiet", "--omega0", "0.2", "--out", str(tmp_path), timeout_s=120)
    assert run.code == 4, run.stdout + run.stderr  # nothing changed on the vehicle (README "Exit status")
    assert "condition (23)" in run.stderr
    assert not list(tmp_path.glob("*.tuned.parm")) and not list(tmp_path.glob("backup-*"))
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["tuned_params_file"] is None and report["design"]["stability"]["stable"] is False


# -- dialect detection through 20 % loss + 150 ± 30 ms ----------------------------------------------------------

def _peer(dialect: str) -> ScriptedVehicle:
    """A vehicle with the probe parameters of ``dialect`` that ignores unknown names (ArduSub <= 4.6)."""
    params = default_params()
    if dialect == "ipd":
        params.update({"IPD_YAW_KI": PeerParam(0.0), "PSC_POSZ_P": PeerParam(3.0)})
    elif dialect == "ardusub-4.6":
        params["PSC_POSZ_P"] = PeerParam(3.0)
    else:
        params["PSC_D_POS_P"] = PeerParam(3.0)
    return ScriptedVehicle(params=params, param_error_for_unknown=False)


def _detect(dialect: str, seed: int) -> str:
    peer = _peer(dialect)
    try:
        with LossyProxy(f"127.0.0.1:{peer.port}", loss=0.2, latency_s=0.15, jitter_s=0.03, seed=seed) as proxy:
            link = MavlinkLink.connect(f"udpout:{proxy.address}", timeout_s=15.0)
            try:
                return resolve_dialect(link, "auto")
            finally:
                link.close()
    finally:
        peer.close()


@pytest.mark.parametrize("dialects", [
    # the cases: ATC_* gains written to an IPD_* vehicle after one lost answer; 4.7 taken for bad input
    pytest.param(("ipd", "ardusub-4.7"), id="ipd+4.7"),
    pytest.param(("ardusub-4.6",), id="4.6", marks=pytest.mark.slow),  # two parameter lists per run: slower
])
def test_dialect_detection_through_a_lossy_link(dialects: tuple[str, ...]) -> None:
    cases = [(dialect, seed) for dialect in dialects for seed in range(10)]
    with ThreadPoolExecutor(max_workers=len(cases)) as pool:  # independent peers and proxies: all at once
        found = list(pool.map(lambda case: _detect(*case), cases))
    assert found == [dialect for dialect, _ in cases]  # 10 of 10 seeds for each dialect
