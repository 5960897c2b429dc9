"""Issue 13's time target (tune-depth <= 45 s, tune-yaw <= 30 s of vehicle time): heave oscillates where the vehicle
is when that is safe (the envelope less the expected excursion), and the experiments of an axis are chained in
flight (one override, the relay's settings changed at a switch, the transient cycle discarded)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from selfosc_mav.experiment.approach import safe_band
from selfosc_mav.experiment.plan import Envelope, ExperimentPlan, Progress
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import CHAIN_HISTORY_S, RelayExperiment
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import MODE_MANUAL
from tests.support.fake_link import FakeLink, FakePlant
from tests.unit.test_depth_approach import HoldingFake

ENVELOPE = Envelope(min_depth_m=1.0, max_depth_m=30.0)


def heave_plan(hysteresis: float = 0.5, amplitude: float = 0.5, **kwargs: object) -> ExperimentPlan:
    # paper Table 4's relay on FALCON heave: x_a 0.5 m, C 200 N of 400 N full scale
    return ExperimentPlan(axis="heave", channel=3, relay=RelaySettings(hysteresis=hysteresis, amplitude=amplitude),
                          setpoint=-5.0, depth_start="band", settle_s=0.5, telemetry_rate_hz=100.0,
                          max_duration_s=120.0, envelope=ENVELOPE, **kwargs)  # type: ignore[arg-type]


def test_the_safe_band_is_the_envelope_less_three_hystereses_or_one_metre() -> None:
    assert safe_band(heave_plan(hysteresis=0.5)) == (2.5, 28.5, 1.5)  # 3 x 0.5 m
    assert safe_band(heave_plan(hysteresis=0.1)) == (2.0, 29.0, 1.0)  # at least 1 m
    narrow = replace(heave_plan(), envelope=Envelope(min_depth_m=1.0, max_depth_m=3.0))
    assert safe_band(narrow) == (2.0, 2.0, 1.5)  # narrower than two margins: its middle


def test_inside_the_band_the_relay_oscillates_where_the_vehicle_is(tmp_path: Path) -> None:
    link = HoldingFake(depth_m=20.0)
    record = RelayExperiment(link, heave_plan(), tmp_path / "r.json").run().record
    assert record.outcome == "complete"
    assert record.approach_s is None and not link.targets  # no depth hold, no depth target sent
    # the setpoint is where the 0.5 s settle ended (FALCON sinks: δ 10 N), not the profile's 5 m
    assert -record.setpoint == pytest.approx(20.0, abs=0.1)
    assert -record.setpoint == pytest.approx(-record.value[record.relay_start_index - 1], abs=1e-12)
    assert "oscillates about the depth the vehicle is at (20.0" in record.notes[0]
    assert "safe band [2.50, 28.50] m" in record.notes[0]


def test_near_the_band_the_relay_drives_the_vehicle_in() -> None:
    link = HoldingFake(depth_m=30.3)  # 1.8 m below the band's 28.5 m (outside the envelope, within 0.5 m of it)
    record = RelayExperiment(link, heave_plan()).run().record
    assert record.outcome == "complete" and record.approach_s is None and not link.targets
    assert -record.setpoint == pytest.approx(28.5)  # the band's edge
    assert "the relay drives it to 28.50 m" in record.notes[0]


def test_far_from_the_band_the_depth_hold_takes_it_in() -> None:
    link = HoldingFake(depth_m=35.0)  # 6.5 m below the band (outside the envelope: may come in)
    record = RelayExperiment(link, heave_plan()).run().record
    assert record.outcome == "complete"
    assert record.approach_s is not None and record.approach_s > 0.0
    assert {value for _, kind, value in link.targets if kind == "depth_m"} == {28.0}
    assert "depth hold takes it to 28.00 m" in record.notes[0]
    # done once inside the band and slow, not when settled within APPROACH_TOL_M of 28 m
    assert -record.value[0] == pytest.approx(28.5, abs=0.3)
    assert link.mode == MODE_MANUAL


def test_chained_experiments_share_one_flight_and_keep_their_own_records(tmp_path: Path) -> None:
    # FALCON yaw (paper Table 1: I_r 80, k_r 300 N·m·s, 600 N·m full scale), the two relays of Table 2
    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, full_scale=600.0), sample_rate_hz=200.0, armed=True)
    first = ExperimentPlan(axis="yaw", channel=4, relay=RelaySettings(math.radians(10.0), 0.5), settle_s=0.5,
                           telemetry_rate_hz=200.0)
    second = replace(first, relay=RelaySettings(math.radians(20.0), 0.5))
    progress: list[Progress] = []
    results = RelayExperiment(link, first, tmp_path / "1.json", progress.append).run_chain(
        [(second, tmp_path / "2.json")])
    r1, r2 = (RunRecord.load(tmp_path / f"{n}.json") for n in (1, 2))
    assert [r.outcome for r in (r1, r2)] == ["complete", "complete"]
    # the progress names the experiment in flight: settle and relay of 1, then relay of 2 (no settle of its own)
    assert [(p.experiment, p.phase) for i, p in enumerate(progress)
            if i == 0 or (progress[i - 1].experiment, progress[i - 1].phase) != (p.experiment, p.phase)] == [
        (1, "settle"), (1, "relay"), (2, "relay")]
    assert r2.setpoint == r1.setpoint and r2.hysteresis == pytest.approx(math.radians(20.0))
    # the second record begins with the first's last second, and its relay phase one sample before the switch
    # the first stopped at: that switch opens its first (discarded) cycle
    history = r2.time_s[: r2.relay_start_index + 2]
    assert history == r1.time_s[len(r1.time_s) - len(history):]
    assert history[-1] - history[0] == pytest.approx(CHAIN_HISTORY_S, abs=0.01)
    assert r2.command[r2.relay_start_index] == -r2.command[r2.relay_start_index + 1] == -0.5
    assert r2.time_s[r2.relay_start_index + 2] > r1.time_s[-1]  # no gap, no neutral, no settle in between
    assert all(c != 0.0 for c in r2.command)
    assert "chained to the experiment before it in flight" in r2.notes[0]
    # the limit cycles are those of Table 2 (X_m 14°, ω 3.722; 24.4°, 2.547; a 200 Hz sampled relay within 3 %)
    c1, c2 = results[0].limit_cycle, results[1].limit_cycle
    assert math.degrees(c1.amplitude) == pytest.approx(14.0, rel=0.03)
    assert c1.omega_rad_s == pytest.approx(3.722, rel=0.03)
    assert math.degrees(c2.amplitude) == pytest.approx(24.4, rel=0.03)
    assert c2.omega_rad_s == pytest.approx(2.547, rel=0.03)
    assert link.was_released([4])
    # both together in under ten periods of the slower cycle: 1 + 2 analysed cycles each, no settle between
    assert r2.time_s[-1] - r1.time_s[r1.relay_start_index] < 10 * 2 * math.pi / 2.547


def test_an_abort_in_the_chained_experiment_keeps_the_first_record_complete(tmp_path: Path) -> None:
    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, full_scale=600.0), sample_rate_hz=200.0, armed=True)
    first = ExperimentPlan(axis="yaw", channel=4, relay=RelaySettings(math.radians(10.0), 0.5), settle_s=0.5,
                           telemetry_rate_hz=200.0)
    # the second relay's excursion (about 24°) is beyond its envelope's 15°: it aborts
    second = replace(first, relay=RelaySettings(math.radians(20.0), 0.5),
                     envelope=Envelope(max_excursion_rad=math.radians(15.0)))
    with pytest.raises(Exception, match=r"excursion|heading"):
        RelayExperiment(link, first, tmp_path / "1.json").run_chain([(second, tmp_path / "2.json")])
    r1, r2 = (RunRecord.load(tmp_path / f"{n}.json") for n in (1, 2))
    assert (r1.outcome, r2.outcome, r2.abort_reason) == ("complete", "aborted", "excursion")
    assert link.was_released([4])
