"""The relay experiment state machine on the FakeLink: limit cycle, safety aborts, nothing lost."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from selfosc_mav.errors import ExperimentAbort
from selfosc_mav.experiment.plan import Envelope, ExperimentPlan, Progress
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.estimators import estimate_parameters
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import MODE_MANUAL, MODE_STABILIZE
from tests.support.fake_link import FakeLink, FakePlant

# FALCON yaw, paper Table 1 (I_r 80, k_r 300), through a 600 N·m full-scale yaw command.
FALCON_YAW = {"alpha": 80.0, "k_lin": 300.0, "full_scale": 600.0}
RATE_HZ = 200.0


def falcon_link(**kwargs: object) -> FakeLink:
    return FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True, **kwargs)  # type: ignore[arg-type]


def yaw_plan(**overrides: object) -> ExperimentPlan:
    base: dict[str, object] = {
        "axis": "yaw",
        "channel": 4,
        # Paper Table 2 experiment 1: x_a = 10°, C = 300 N·m = 0.5 of 600 N·m.
        "relay": RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5),
        "settle_s": 0.5,
        "max_duration_s": 30.0,
        "telemetry_rate_hz": RATE_HZ,
    }
    base.update(overrides)
    return ExperimentPlan(**base)  # type: ignore[arg-type]


def test_falcon_yaw_limit_cycle_and_estimates(tmp_path: Path) -> None:
    link = falcon_link()
    path = tmp_path / "yaw.record.json"
    progress: list[Progress] = []
    result = RelayExperiment(link, yaw_plan(), path, progress.append).run()
    cycle = result.limit_cycle
    assert cycle.steady
    # Paper Table 2: X_m = 14° (printed rounded), ω = 3.722 rad/s; a 200 Hz sampled relay lands within 3%.
    assert math.degrees(cycle.amplitude) == pytest.approx(14.0, rel=0.03)
    assert cycle.omega_rad_s == pytest.approx(3.722, rel=0.03)
    relay = RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5)
    est = estimate_parameters(cycle, relay, delay_s=0.5 / RATE_HZ)
    # Table 2: Ĩ_r = 78.97, k̃_r = 298.48 [N·m units] = normalized × 600.
    assert est.alpha * 600.0 == pytest.approx(78.97, rel=0.03)
    assert est.k_lin * 600.0 == pytest.approx(298.48, rel=0.03)
    # Done quickly: the steady-state test stopped it well before the time limit.
    assert result.record.relay_duration_s() < 12.0
    saved = RunRecord.load(path)
    assert saved.outcome == "complete"
    assert len(saved.time_s) == len(result.record.time_s) > 100
    assert link.was_released([4])
    assert link.status().custom_mode == MODE_MANUAL
    assert {p.phase for p in progress} == {"settle", "relay"}
    assert progress[-1].cycles >= 4  # min_cycles (4) full cycles seen before the final switch
    assert progress[-1].amplitude == pytest.approx(cycle.amplitude, rel=0.02)


def test_every_sample_is_answered_once() -> None:
    link = falcon_link()
    result = RelayExperiment(link, yaw_plan()).run()
    answers = [o for o in link.overrides if o.channels.get(4) not in (0, None)]
    # Lock-step rule (docs/contracts.md): one override per sample, then the release (1500, 0).
    assert len(answers) == len(result.record.time_s) + 1


def test_link_drop_aborts_releases_and_keeps_record(tmp_path: Path) -> None:
    link = falcon_link()
    link.inject_link_drop(after_samples=600)
    path = tmp_path / "drop.record.json"
    with pytest.raises(ExperimentAbort) as info:
        RelayExperiment(link, yaw_plan(), path).run()
    assert info.value.reason == "link_lost"
    saved = RunRecord.load(path)
    assert saved.outcome == "aborted" and saved.abort_reason == "link_lost"
    assert len(saved.time_s) > 400
    assert link.was_released([4])


def test_pilot_mode_change_aborts(tmp_path: Path) -> None:
    link = falcon_link()
    link.inject_mode_change(at_time_s=3.0, mode=MODE_STABILIZE)
    with pytest.raises(ExperimentAbort) as info:
        RelayExperiment(link, yaw_plan(), tmp_path / "r.json").run()
    assert info.value.reason == "mode_changed"
    assert link.was_released([4])
    # The pilot's mode is left alone.
    assert link.status().custom_mode == MODE_STABILIZE


def test_pilot_disarm_aborts(tmp_path: Path) -> None:
    link = falcon_link()
    link.inject_disarm(at_time_s=3.0)
    with pytest.raises(ExperimentAbort) as info:
        RelayExperiment(link, yaw_plan(), tmp_path / "r.json").run()
    assert info.value.reason == "disarmed"
    assert link.was_released([4])


def test_heading_excursion_aborts(tmp_path: Path) -> None:
    link = falcon_link()
    plan = yaw_plan(envelope=Envelope(max_excursion_rad=math.radians(12.0)))  # the cycle reaches ~14°
    with pytest.raises(ExperimentAbort, match=r"more than the allowed 12\.0°") as info:
        RelayExperiment(link, plan, tmp_path / "r.json").run()
    assert info.value.reason == "excursion"
    assert link.was_released([4])


def test_depth_envelope_aborts() -> None:
    # FALCON heave sinks (δ = W − B = 10 N, Table 3); a shallow floor of the envelope stops it.
    link = FakeLink(heave=FakePlant(alpha=130.0, k_lin=200.0, delta=10.0, full_scale=400.0, x0=-2.0),
                    sample_rate_hz=100.0, armed=True)
    plan = ExperimentPlan(axis="heave", channel=3, relay=RelaySettings(hysteresis=0.5, amplitude=0.5),
                          setpoint=-5.0, settle_s=0.0, telemetry_rate_hz=100.0,
                          envelope=Envelope(min_depth_m=1.0, max_depth_m=4.0))
    with pytest.raises(ExperimentAbort, match=r"depth 4\.0\d m is outside") as info:
        RelayExperiment(link, plan).run()
    assert info.value.reason == "excursion"
    assert link.was_released([3])


def test_disarmed_vehicle_is_not_touched() -> None:
    link = FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=False)
    with pytest.raises(ExperimentAbort, match="disarmed") as info:
        RelayExperiment(link, yaw_plan()).run()
    assert info.value.reason == "disarmed"
    assert link.overrides == []


def test_arm_on_request() -> None:
    link = FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=False)
    result = RelayExperiment(link, yaw_plan(arm_if_disarmed=True)).run()
    assert result.record.outcome == "complete"


def test_slow_telemetry_is_refused_before_any_override() -> None:
    link = falcon_link()
    link.inject_telemetry_rate_limit(20.0)
    with pytest.raises(ExperimentAbort, match=r"20\.0 Hz, below 80% of the 200 Hz") as info:
        RelayExperiment(link, yaw_plan()).run()
    assert info.value.reason == "telemetry_rate"
    assert link.overrides == []


def test_a_rate_request_that_takes_effect_late_is_asked_again_not_refused() -> None:
    # one measurement at the old rate (a lost SET_MESSAGE_INTERVAL, or old-rate messages still in flight on a
    # 150 ms link): the rate is asked for again and measured again before anything is refused
    link = falcon_link()
    link.inject_telemetry_rate_limit(20.0, measurements=1)
    result = RelayExperiment(link, yaw_plan()).run()
    assert result.record.outcome == "complete"
    assert result.record.telemetry_rate_hz == pytest.approx(RATE_HZ)
    assert [r[:2] for r in link.rate_requests if r[0] == "ATTITUDE"] == [("ATTITUDE", RATE_HZ)] * 2


def test_ctrl_c_releases_and_saves(tmp_path: Path) -> None:
    link = falcon_link()

    def interrupt(p: Progress) -> None:
        if p.phase == "relay" and p.elapsed_s > 2.0:
            raise KeyboardInterrupt

    path = tmp_path / "int.record.json"
    with pytest.raises(KeyboardInterrupt):
        RelayExperiment(link, yaw_plan(), path, interrupt).run()
    assert link.was_released([4])
    saved = RunRecord.load(path)
    assert (saved.outcome, saved.abort_reason) == ("aborted", "interrupted")


def test_no_oscillation_times_out(tmp_path: Path) -> None:
    # A relay too weak to leave the hysteresis band never switches: abort with advice, record kept.
    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, delta=200.0, full_scale=600.0),
                    sample_rate_hz=RATE_HZ, armed=True)
    plan = yaw_plan(relay=RelaySettings(hysteresis=math.radians(10.0), amplitude=0.1), max_duration_s=5.0,
                    envelope=Envelope(max_excursion_rad=math.pi))
    with pytest.raises(ExperimentAbort, match="no usable limit cycle") as info:
        RelayExperiment(link, plan, tmp_path / "r.json").run()
    assert info.value.reason == "timeout"
    assert RunRecord.load(tmp_path / "r.json").abort_reason == "timeout"


def buoyant_heave_link(depth_m: float) -> FakeLink:
    # A slightly buoyant vehicle (δ = W − B = −2 N) floating near the surface, FALCON Table 3 inertia and drag.
    return FakeLink(heave=FakePlant(alpha=130.0, k_lin=200.0, delta=-2.0, full_scale=400.0, x0=-depth_m),
                    sample_rate_hz=100.0, armed=True)


def heave_plan(setpoint: float | None) -> ExperimentPlan:
    return ExperimentPlan(axis="heave", channel=3, relay=RelaySettings(hysteresis=0.5, amplitude=0.5),
                          setpoint=setpoint, settle_s=0.5, telemetry_rate_hz=100.0, max_duration_s=120.0,
                          envelope=Envelope(min_depth_m=1.0, max_depth_m=20.0))


def test_heave_approaches_the_setpoint_from_the_surface() -> None:
    link = buoyant_heave_link(0.2)
    result = RelayExperiment(link, heave_plan(setpoint=-5.0)).run()
    assert result.record.outcome == "complete"
    # The relay drove it down into the envelope and oscillated about 5 m: the centre of the last cycles.
    assert -result.record.value[-1] == pytest.approx(5.0, abs=1.5)
    # Eq. (6) still sees the bias: (T_H − T_L)/(T_H + T_L)·C = δ/full scale = −2/400.
    relay = RelaySettings(hysteresis=0.5, amplitude=0.5)
    assert estimate_parameters(result.limit_cycle, relay).delta == pytest.approx(-2.0 / 400.0, abs=0.002)


def test_heave_outside_without_setpoint_is_refused() -> None:
    link = buoyant_heave_link(0.2)
    with pytest.raises(ExperimentAbort, match=r"outside the allowed.*give a setpoint depth") as info:
        RelayExperiment(link, heave_plan(setpoint=None)).run()
    assert info.value.reason == "excursion"
    assert link.was_released([3])


def test_heave_drifting_out_while_settling_may_come_back() -> None:
    # Starts just inside (1.05 m), floats up past 1 m during the neutral settle: the relay brings it back.
    link = buoyant_heave_link(1.05)
    plan = ExperimentPlan(axis="heave", channel=3, relay=RelaySettings(hysteresis=0.5, amplitude=0.5),
                          setpoint=-5.0, settle_s=5.0, telemetry_rate_hz=100.0, max_duration_s=120.0,
                          envelope=Envelope(min_depth_m=1.0, max_depth_m=20.0))
    assert RelayExperiment(link, plan).run().record.outcome == "complete"


def test_heave_leaving_the_envelope_after_entering_aborts() -> None:
    # Setpoint 19.5 m with ±0.5 m hysteresis and a 20 m floor: the oscillation overshoots the floor.
    link = buoyant_heave_link(15.0)
    with pytest.raises(ExperimentAbort, match=r"depth 20\.\d\d m is outside") as info:
        RelayExperiment(link, heave_plan(setpoint=-19.5)).run()
    assert info.value.reason == "excursion"


def test_override_echo_is_recorded_at_the_telemetry_rate_and_times_the_command_path(tmp_path: Path) -> None:
    # The FakeLink applies an override at once and reports RC_CHANNELS with each sample, so every switch
    # shows in the next report: delay bracketed by [0, one sample interval] (analytic, 1/200 Hz = 5 ms).
    from selfosc_mav.analysis import record_echo_delay

    link = falcon_link()
    record = RelayExperiment(link, yaw_plan(), tmp_path / "r.json").run().record
    assert ("RC_CHANNELS", RATE_HZ, "SET_MESSAGE_INTERVAL") in link.rate_requests
    assert record.echo_channel == 4 and len(record.echo_time_s) == len(record.echo_pwm_us) > 100
    assert record.echo_time_s[0] >= record.time_s[record.relay_start_index]  # kept from the relay phase on
    assert record.pilot_watch is True and not record.notes
    echo = record_echo_delay(record)
    assert echo is not None and echo.switches >= 6
    assert echo.lower_s == pytest.approx(0.0, abs=1e-9)
    assert echo.upper_s == pytest.approx(1.0 / RATE_HZ, rel=1e-6)


def test_no_echo_when_disabled_or_not_reported(tmp_path: Path) -> None:
    from selfosc_mav.analysis import record_echo_delay

    link = falcon_link()
    record = RelayExperiment(link, yaw_plan(echo_rate_hz=0.0), tmp_path / "a.json").run().record
    assert record.echo_channel is None and not record.echo_time_s
    assert all(message != "RC_CHANNELS" for message, _, _ in link.rate_requests)
    # turned off by the profile: runs, but warned and noted in the record (no pilot watch)
    assert record.pilot_watch is False and "RC4 is NOT watched" in record.notes[0]
    assert RunRecord.load(tmp_path / "a.json").pilot_watch is False
    # a vehicle that never sends RC_CHANNELS, allowed to run blind: asked, nothing recorded, no delay claimed
    silent = falcon_link(rc_channels=False)
    record = RelayExperiment(silent, yaw_plan(require_pilot_watch=False), tmp_path / "b.json").run().record
    assert record.echo_channel == 4 and not record.echo_time_s
    assert record_echo_delay(record) is None
    assert record.pilot_watch is False and "no RC_CHANNELS report arrived for 1.0 s" in record.notes[0]


def test_no_echo_refuses_to_run_blind(tmp_path: Path) -> None:
    # The vehicle never reports RC_CHANNELS: after ECHO_STALE_S (1 s of vehicle time) without one the
    # experiment stops instead of fighting a pilot it cannot see; released, nothing identified.
    silent = falcon_link(rc_channels=False)
    path = tmp_path / "c.record.json"
    with pytest.raises(ExperimentAbort, match="cannot see pilot input on RC4") as info:
        RelayExperiment(silent, yaw_plan(), path).run()
    assert info.value.reason == "no_echo"
    assert silent.was_released([4])
    record = RunRecord.load(path)
    assert (record.outcome, record.abort_reason) == ("aborted", "no_echo")
    # stopped 1 s (ECHO_STALE_S) after the first sample the watch judged, within one sample interval
    assert record.time_s[-1] - record.time_s[0] == pytest.approx(1.0, abs=2.0 / RATE_HZ)
