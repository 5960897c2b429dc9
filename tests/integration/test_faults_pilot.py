"""Issue 10 over real UDP: a second ground station (the pilot) takes the tuned channel mid-relay, and the
companion is SIGKILLed mid-relay.

The pilot is an :class:`Observer` with the GCS system id 255: the simulator, like ArduSub, accepts RC
overrides and MANUAL_CONTROL from any peer with the GCS sysid (``SYSID_MYGCS``) and applies the latest per
channel (ardusub-mavlink.md §3.2–3.3), whichever of the two peers sent it.
"""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from selfosc_mav.experiment.record import RunRecord
from sim.pytest_plugin import SimFactory
from sim.testing import SimProcess
from tests.integration.conftest import ROOT, Observer, run_cli

IPD_YAW = ["IPD_YAW_KI", "IPD_YAW_KP", "IPD_YAW_KD", "IPD_YAW_KNL", "IPD_YAW_RLIM", "IPD_YAW_FF"]
RELAY_PWM = (1300, 1700)  # C = 0.5 of full stick on RC 4 (FALCON yaw profile, 300 of 600 N·m)
PILOT_PWM = 1580  # the pilot's yaw: RC override 1580 µs, or MANUAL_CONTROL r = 400 at JS_GAIN_DEFAULT 0.5
# A joystick's MANUAL_CONTROL comes at 20-25 Hz of real time (QGroundControl's default 25 Hz). The lock-step
# simulator runs vehicle time several times faster than the wall clock here, so the pilot is paced by the
# vehicle time it sees: one message per 40 ms of it, a 25 Hz joystick in the vehicle's terms.
PILOT_PERIOD_S = 0.04


def long_falcon(tmp_path: Path) -> Path:
    """FALCON with the yaw experiment kept running (no evidence, steady or cycle stop) until something stops it."""
    text = (ROOT / "params/vehicles/falcon.toml").read_text().replace(
        "channel = 4\n", "channel = 4\nevidence_rel_std = 1e-9\nmin_cycles = 100\nmax_cycles = 200\n"
                         "max_duration_s = 300.0\n", 1)
    profile = tmp_path / "falcon-long.toml"
    profile.write_text(text)
    return profile


def start_tune(sim: SimProcess, out: Path, profile: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{sim.address}", "--profile", str(profile),
           "tune-yaw", "--arm", "--quiet", "--out", str(out)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def drain(obs: Observer, seen: dict[str, Any]) -> None:
    """Read everything queued; keep the newest vehicle time and the wall time of the last relay echo."""
    while True:
        msg = obs.conn.recv_match(blocking=False)
        if msg is None:  # pymavlink may return None with datagrams still queued: ask the socket
            if not select.select([obs.conn.port], [], [], 0.0)[0]:
                return
            continue
        if msg.get_type() == "RC_CHANNELS":
            seen["t_s"] = max(seen.get("t_s", 0.0), msg.time_boot_ms / 1000.0)
            if msg.chan4_raw in RELAY_PWM:
                seen["last_relay_wall"] = time.monotonic()
                seen["relay_echoes"] = seen.get("relay_echoes", 0) + 1


def wait_relay(obs: Observer, proc: subprocess.Popen[str], seen: dict[str, Any], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while seen.get("relay_echoes", 0) < 200:  # 1 s of relay at 200 Hz: well inside the oscillation
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the relay did not start"
        obs.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        time.sleep(0.02)
        drain(obs, seen)


def send_pilot(obs: Observer, how: str) -> None:
    if how == "rc_override":  # channels 1-8: 65535 = leave alone; 9-18: 0 = leave alone
        chans = [65535] * 8 + [0] * 10
        chans[3] = PILOT_PWM
        obs.conn.mav.rc_channels_override_send(1, 1, *chans)
    else:  # yaw ch4 = 1500 + 0.4·g·r with g = JS_GAIN_DEFAULT 0.5 (§3.3): r = 400 → 1580; z = 500 neutral
        obs.conn.mav.manual_control_send(1, 0, 0, 500, 400, 0)


def records(out: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(out.glob("*.record.json"))]


@pytest.mark.parametrize("how", ["rc_override", "manual_control"])
def test_pilot_takes_the_channel_mid_relay(start_sim: Callable[..., SimProcess], tmp_path: Path, how: str) -> None:
    sim = start_sim("falcon")
    pilot = Observer(sim.address, sysid=255)  # a second GCS with the GCS sysid: its overrides count
    try:
        before = {n: pilot.read_param(n) for n in IPD_YAW}
        proc = start_tune(sim, tmp_path, long_falcon(tmp_path))
        try:
            seen: dict[str, Any] = {}
            wait_relay(pilot, proc, seen)
            drain(pilot, seen)
            first_pilot_t_s, first_pilot_wall = seen["t_s"], time.monotonic()
            deadline = first_pilot_wall + 30.0
            next_pilot_s = first_pilot_t_s
            while proc.poll() is None and time.monotonic() < deadline:
                if seen["t_s"] >= next_pilot_s:
                    send_pilot(pilot, how)
                    seen["pilot_messages"] = seen.get("pilot_messages", 0) + 1
                    next_pilot_s = seen["t_s"] + PILOT_PERIOD_S
                time.sleep(0.001)
                drain(pilot, seen)
            _, stderr = proc.communicate(timeout=30)
        finally:
            proc.kill()
        assert proc.returncode == 1, stderr
        assert "experiment aborted (pilot)" in stderr
        assert f"pilot input on RC4: the vehicle applied {PILOT_PWM} µs" in stderr
        [record] = records(tmp_path)  # the first experiment's record, saved; no second experiment
        assert (record["outcome"], record["abort_reason"], record["pilot_watch"]) == ("aborted", "pilot", True)
        # issue 10 target: within 0.5 s of vehicle time of the first pilot message (whose arrival the newest
        # report the pilot had seen bounds from below); the deciding report's stamp is in the message
        found = re.search(rf"applied {PILOT_PWM} µs at t=(\d+\.\d+) s", stderr)
        assert found is not None
        decided_s = float(found.group(1))
        # a frame's report may arrive after its sample was answered: then it is judged with the next sample,
        # which gets no relay command (so the last sample recorded is at most that report's frame)
        assert record["time_s"][-1] <= decided_s
        frame_s = 1.0 / 200.0  # FALCON telemetry rate (params/vehicles/falcon.toml): one lock-step frame
        assert 0.0 < decided_s + frame_s - first_pilot_t_s <= 0.5, (decided_s, first_pilot_t_s)
        # wall time: the last report of a relay value the pilot saw, after its first message (bounded loosely:
        # a loaded machine slows both sides; measured ~0.05 s on an idle one)
        assert seen["last_relay_wall"] - first_pilot_wall < 2.0
        print(f"pilot ({how}) seen {decided_s - first_pilot_t_s:.3f} s of vehicle time after its first message; "
              f"last relay value reported {seen['last_relay_wall'] - first_pilot_wall:.3f} s of wall time after it; "
              f"{seen['pilot_messages']} pilot messages")
        # nothing written: no backup, no tuned file, the vehicle's gains as they were
        assert not list(tmp_path.glob("backup-*")) and not list(tmp_path.glob("*.tuned.parm"))
        assert {n: pilot.read_param(n) for n in IPD_YAW} == before
    finally:
        pilot.close()


def test_sigkill_mid_relay_leaves_a_loadable_journal(start_sim: Callable[..., SimProcess], tmp_path: Path) -> None:
    sim = start_sim("falcon")
    obs = Observer(sim.address)
    try:
        proc = start_tune(sim, tmp_path, long_falcon(tmp_path))
        try:
            deadline = time.monotonic() + 90.0
            journal: Path | None = None
            relay_s = 0.0
            while relay_s < 9.0:  # ~5 FALCON yaw periods (ω = 3.7 rad/s, paper Table 2): enough to identify
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, f"only {relay_s:.1f} s of relay journaled"
                time.sleep(0.2)
                obs.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                journal = next(iter(tmp_path.glob("*.record.jsonl")), None)
                if journal is not None:
                    relay_s = journal_relay_s(journal)
            os.kill(proc.pid, signal.SIGKILL)
            proc.communicate(timeout=30)
        finally:
            proc.kill()
        assert proc.returncode == -signal.SIGKILL
        assert journal is not None and not list(tmp_path.glob("*.record.json"))  # no final record: killed
        record = RunRecord.load(journal)
        assert record.outcome == "running" and record.relay_duration_s() >= 9.0
        assert len(record.echo_time_s) > 1000  # the override echo too
        run = run_cli("--profile", "falcon", "analyze", str(journal))
        assert run.code == 0, run.stdout + run.stderr  # identified, designed, stable
        assert f"{journal}: the run did not finish" in run.stderr and "I-PD: KI" in run.stdout
        # the killed run's samples identify FALCON yaw: I_r = 80 N·m·s²/rad (paper Table 1) within 5 %
        found = re.search(r"physical: α ([\d.]+)", run.stdout)
        assert found is not None and float(found.group(1)) == pytest.approx(80.0, rel=0.05)
    finally:
        obs.close()


def journal_relay_s(path: Path) -> float:
    """Vehicle seconds of relay in a journal being written (the last line may be cut short)."""
    start: int | None = None
    times: list[float] = []
    for line in path.read_text().splitlines():
        try:
            obj = json.loads(line)
        except json.JSONDecodeError:
            break
        if "s" in obj:
            times.append(obj["s"][0])
        elif "set" in obj and "relay_start_index" in obj["set"]:
            start = obj["set"]["relay_start_index"]
    if start is None or len(times) <= start + 1:
        return 0.0
    return times[-1] - times[start]


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_no_false_pilot_through_a_lossy_link(selfosc_sim: SimFactory, tmp_path: Path, seed: int) -> None:
    # Issue 10's campaign link (20 % loss, 150 ms ± 30 ms each way, 10 % duplication, reordering) in real
    # time (no lock-step: the proxy's latency would make every frame wait for the fallback): stale, late
    # and duplicated echoes of our own commands never look like a pilot. A dry run, so nothing is written.
    from tests.support.lossy_proxy import LossyProxy

    sim = selfosc_sim("--profile", "falcon", speedup=1)
    with LossyProxy(sim.address, loss=0.2, latency_s=0.15, jitter_s=0.03, duplicate=0.1, seed=seed) as proxy:
        run = run_cli("--connect", f"udpout:{proxy.address}", "--profile", "falcon", "tune-yaw", "--arm",
                      "--quiet", "--dry-run", "--dialect", "ipd", "--out", str(tmp_path), timeout_s=200.0)
    assert "(pilot)" not in run.stderr, run.stderr
    done = records(tmp_path)
    assert all(r["abort_reason"] != "pilot" for r in done)
    # at 20 % loss the measured rate is about 80 % of the 200 Hz asked, so an experiment may be refused
    # (telemetry_rate, exit 1): an honest abort, not a false pilot; at least one ran its relay to the end
    complete = [r for r in done if r["outcome"] == "complete"]
    assert complete and all(r["pilot_watch"] is True and len(r["echo_time_s"]) > 500 for r in complete), run.stderr
    assert run.code in (4, 1), run.stdout + run.stderr  # a dry run done (4: nothing changed), or refused
