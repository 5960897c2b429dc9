"""tune-yaw --arm --verify through a router that resets the stream rates (MAVProxy's default --streamrate 4), over
real UDP: the run either holds its rates (the re-requests win) or stops with exit 1 and a message naming the
cause; either way nothing is half-written, the override is released and the records are saved."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sim.testing import SimProcess
from tests.integration.conftest import Observer, run_cli
from tests.integration.test_faults_udp import IPD_YAW, records, released, watch_rc
from tests.support.router import StreamRateRouter


@pytest.mark.parametrize("period_s", [2.0])
def test_tune_yaw_through_a_stream_rate_router(start_sim: Callable[..., SimProcess],
                                               observer: Callable[[str], Observer], tmp_path: Path,
                                               period_s: float) -> None:
    sim = start_sim("falcon")
    obs = observer(sim.address)  # beside the router, straight to the vehicle: what the vehicle really does
    before = {n: obs.read_param(n) for n in IPD_YAW}
    report_path = tmp_path / "tune-yaw.json"
    # every 2 s of wall time (MAVProxy: 15 s), so that resets fall in every phase of a lock-step run
    with StreamRateRouter(sim.address, period_s=period_s, first_s=3.0) as router:
        run = run_cli("--connect", f"udpout:{router.address}", "--profile", "falcon", "tune-yaw", "--arm",
                      "--quiet", "--verify", "--out", str(tmp_path), "--json", str(report_path))
        resets = router.resets
    assert resets >= 2, "the router did not reset the rates during the run"
    assert run.code in (0, 1, 3, 4), run.stderr + run.stdout  # tuned, stopped, kept short, or put back
    watch_rc(obs)
    released(obs)  # RC 4 back at neutral on the vehicle: the override is released
    saved = records(tmp_path)
    assert saved, "no run record saved"
    assert not list(tmp_path.glob("*.record.jsonl")), "a journal left behind: a record was not written whole"
    # the resets reached the experiments: their episodes are in the records, none silently
    episodes = [ep for rec in saved for ep in rec.get("rate_episodes", [])]
    assert episodes, "no rate episode recorded although the router reset the rates"
    assert all(ep["message"] == "ATTITUDE" and ep["longest_gap_s"] > 0.1 for ep in episodes)
    after = {n: obs.read_param(n) for n in IPD_YAW}
    if run.code in (0, 3):
        report = json.loads(report_path.read_text())
        assert report["written"] and report["verified"]
        for name, value in report["params_written"].items():
            assert np.float32(after[name]) == np.float32(value), name
    else:
        stopped = [r for r in saved if r["abort_reason"] == "telemetry_rate"]
        if stopped:
            assert "MAVProxy: --streamrate -1" in run.stderr and "fell from" in run.stderr
        if report_path.exists() and json.loads(report_path.read_text()).get("verified"):
            return  # verified new values kept, the verification step failed afterwards
        assert after == before, "parameters neither at their backup nor at verified new values"


def test_tune_yaw_stops_cleanly_when_the_router_wins(start_sim: Callable[..., SimProcess],
                                                    observer: Callable[[str], Observer], tmp_path: Path) -> None:
    # from 4 s on (normally in the first experiment; on a slow host it may be the pre-check: the same abort), a
    # ground station that sets 4 Hz again after every request of ours: the run must stop, cleanly
    sim = start_sim("falcon")
    obs = observer(sim.address)
    before = {n: obs.read_param(n) for n in IPD_YAW}
    with StreamRateRouter(sim.address, period_s=2.0, first_s=4.0, fight=True) as router:
        run = run_cli("--connect", f"udpout:{router.address}", "--profile", "falcon", "tune-yaw", "--arm",
                      "--quiet", "--verify", "--out", str(tmp_path))
    assert router.resets >= 2
    assert run.code == 1, run.stderr + run.stdout
    assert "experiment aborted (telemetry_rate)" in run.stderr, run.stderr
    assert "MAVProxy: --streamrate -1" in run.stderr
    watch_rc(obs)
    released(obs)
    assert {n: obs.read_param(n) for n in IPD_YAW} == before  # nothing written
    *done, stopped = records(tmp_path)  # the experiments before the one the router stopped are kept too
    assert all(r["outcome"] == "complete" for r in done)
    assert (stopped["outcome"], stopped["abort_reason"]) == ("aborted", "telemetry_rate")
    assert stopped["release_confirmed"] in (True, None)
    assert not list(tmp_path.glob("backup-*"))


def test_verification_step_stops_in_the_hold_when_the_router_wins(start_sim: Callable[..., SimProcess],
                                                                 observer: Callable[[str], Observer],
                                                                 tmp_path: Path) -> None:
    # the experiments run undisturbed; once the verification step sends its first heading target, a ground
    # station sets 4 Hz again after every request of ours: the step stops with the cause named, the previous
    # gains are put back (nothing half-written) and the vehicle is left in its own hold (ALT_HOLD)
    sim = start_sim("falcon")
    obs = observer(sim.address)
    before = {n: obs.read_param(n) for n in IPD_YAW}
    with StreamRateRouter(sim.address, period_s=2.0, start_on="SET_ATTITUDE_TARGET", fight=True) as router:
        run = run_cli("--connect", f"udpout:{router.address}", "--profile", "falcon", "tune-yaw", "--arm",
                      "--quiet", "--verify", "--out", str(tmp_path))
    assert router.resets >= 2, run.stderr + run.stdout
    assert run.code == 1, run.stderr + run.stdout
    assert "verification step aborted (telemetry_rate)" in run.stderr, run.stderr
    assert "MAVProxy: --streamrate -1" in run.stderr and "the previous gains were restored" in run.stderr
    watch_rc(obs)
    released(obs)
    assert {n: obs.read_param(n) for n in IPD_YAW} == before  # (the reads also drop the buffered heartbeats)
    assert obs.wait(lambda m: m.type != 6, "HEARTBEAT", 5.0).custom_mode == 2  # ALT_HOLD (ArduSub mode 2)
    assert all(r["outcome"] == "complete" for r in records(tmp_path))  # the experiments were not touched
