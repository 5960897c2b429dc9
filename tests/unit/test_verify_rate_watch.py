"""The verification step watches the measurement rate as the relay experiment does (issue 12: a router such as
MAVProxy with ``--streamrate 4`` may reset the stream rates at any time): it asks for the rate again when it
falls, and when it cannot be held it stops in the vehicle's hold, naming the cause."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from selfosc_mav.analysis import clear_of_rate_episodes
from selfosc_mav.config import load_profile
from selfosc_mav.design.model_function import model_function
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.link.base import MODE_ALT_HOLD
from selfosc_mav.link.rate_watch import RateEpisode
from selfosc_mav.tune import TuneOptions, tune
from selfosc_mav.verify import StepGuard, VerificationAbort, verify_step_response
from tests.support.fake_link import FakeLink, FakePlant
from tests.support.fake_router import ROUTER_HZ, RouterFake


def _step(link: FakeLink, notes: list[str]) -> float:
    guard = StepGuard(channel=4, telemetry_rate_hz=50.0)
    return verify_step_response(link, "yaw", model_function("bessel", 1.5), math.radians(30.0), 8.0, 0.05,
                                guard=guard, notes=notes).nise


def test_a_reset_rate_is_asked_for_again_and_the_step_completes() -> None:
    link = RouterFake(reset_at_s=4.0, yaw=FakePlant(alpha=1.0, k_lin=3.0), armed=True, sample_rate_hz=50.0)
    notes: list[str] = []
    _step(link, notes)
    assert link.resets == 1
    # asked at the start of the step, then again once the 4 Hz stream showed (a 0.25 s spacing > 10/50 Hz)
    asked = [(m, hz) for m, hz, _ in link.rate_requests if m == "ATTITUDE"]
    assert asked.count(("ATTITUDE", 50.0)) >= 2
    assert ("RC_CHANNELS", 10.0) in [(m, hz) for m, hz, _ in link.rate_requests]  # the pilot watch's echo too
    episode = [n for n in notes if "came too slowly during the verification step" in n]
    assert len(episode) == 1 and "back after" in episode[0]
    assert link.mode != MODE_ALT_HOLD  # completed: the mode found is put back


def test_a_rate_that_cannot_be_held_stops_the_step_in_the_vehicles_hold() -> None:
    link = RouterFake(reset_at_s=4.0, fight=True, yaw=FakePlant(alpha=1.0, k_lin=3.0), armed=True,
                      sample_rate_hz=50.0)
    notes: list[str] = []
    with pytest.raises(VerificationAbort) as caught:
        _step(link, notes)
    abort = caught.value
    assert abort.reason == "telemetry_rate" and abort.moved
    assert "fell from 50 Hz to 4.0 Hz" in str(abort) and "MAVProxy: --streamrate -1" in str(abort)
    # stopped at the end of the grace (3 s of vehicle time after the reset) plus a 4 Hz spacing, and one more
    # sample read to set the hold's target where the vehicle is
    assert 4.0 + 3.0 <= link.time_s <= 4.0 + 3.0 + 2.0 / ROUTER_HZ + 1e-6
    assert link.mode == MODE_ALT_HOLD  # left in the vehicle's hold, not in MANUAL with nothing holding it
    last_target = [value for _, kind, value in link.targets if kind == "heading_rad"][-1]
    assert abs(last_target - link.plants["yaw"].x) < 0.05  # its target is where the vehicle is
    assert any("never came back" in n for n in notes)


def test_without_a_rate_the_step_does_not_watch_it() -> None:
    link = RouterFake(reset_at_s=4.0, fight=True, yaw=FakePlant(alpha=1.0, k_lin=3.0), armed=True,
                      sample_rate_hz=50.0)
    verify_step_response(link, "yaw", model_function("bessel", 1.5), math.radians(30.0), 8.0, 0.05,
                         guard=StepGuard(channel=4))  # the default guard: no telemetry_rate_hz
    assert not [m for m, _, _ in link.rate_requests if m == "ATTITUDE"]


def test_a_gap_in_the_relay_phase_is_left_out_of_the_identification_and_named_in_the_report(tmp_path: Path) -> None:
    # FALCON yaw (paper Tables 1 and 3 behind 600 N·m) at 200 Hz; the router resets the rates to 4 Hz at 3.4 s of
    # vehicle time: early in the relay phase of the first experiment (after the 1 s rate check and the 1 s
    # settle), asked again at once; the clear stretch after it holds enough cycles for the identification
    link = RouterFake(reset_at_s=3.4, yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0),
                      sample_rate_hz=200.0, armed=True)
    outcome = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path, dry_run=True))
    notes = outcome.report.notes
    relay_note = [n for n in notes if n.startswith("experiment 1: ATTITUDE came too slowly in the relay phase")]
    cut_note = [n for n in notes if n.startswith("experiment 1: 1 telemetry gap(s) in the relay phase")]
    assert relay_note and cut_note, notes
    # the second experiment ran undisturbed: its only note says it was chained to the first in flight
    assert [n for n in notes if n.startswith("experiment 2:") and "chained" not in n] == [], notes
    record = RunRecord.load(outcome.records[0])
    (episode,) = record.rate_episodes
    used = outcome.report.experiments[0]
    # the identification used only the stretch after the gap: shorter than the relay phase recorded
    assert used.duration_s < record.relay_duration_s() - (episode.end_s or 0.0) + record.time_s[
        record.relay_start_index] + 1e-6
    # and still the paper's Table 2 within 3 % (FALCON yaw: α 78.97, k_x 298.48)
    assert outcome.report.identified_df_physical is not None
    assert outcome.report.identified_df_physical.alpha == pytest.approx(78.97, rel=0.03)


def test_clear_of_rate_episodes_keeps_the_longest_clear_stretch() -> None:
    t = [0.01 * i for i in range(1001)]  # 10 s at 100 Hz, relay from 1 s
    record = RunRecord(axis="yaw", vehicle_system_id=1, hysteresis=0.1, relay_amplitude=0.5, setpoint=0.0,
                       started_utc="2026-01-01T00:00:00+00:00", relay_start_index=100, time_s=t, value=[0.0] * 1001,
                       rate=[0.0] * 1001, error=[0.0] * 1001, command=[0.0] * 1001,
                       rate_episodes=[RateEpisode(message="ATTITUDE", start_s=3.0, end_s=4.0, rate_before_hz=100.0,
                                                  lowest_hz=4.0, longest_gap_s=0.25, phase="relay"),
                                      RateEpisode(message="ATTITUDE", start_s=8.0, end_s=8.5, rate_before_hz=100.0,
                                                  lowest_hz=4.0, longest_gap_s=0.25, phase="relay")])
    cut, note = clear_of_rate_episodes(record)
    assert note is not None and "2 telemetry gap(s)" in note and "4.0 s from t = 3.0 s to 7.0 s" in note
    assert cut.time_s[cut.relay_start_index] == pytest.approx(4.0) and cut.time_s[-1] == pytest.approx(8.0)
    assert len(record.time_s) == 1001  # the record itself is untouched
    settle_only = record.model_copy(update={"rate_episodes": [record.rate_episodes[0].model_copy(
        update={"start_s": 0.2, "end_s": 0.5, "phase": "settle"})]})
    assert clear_of_rate_episodes(settle_only) == (settle_only, None)
