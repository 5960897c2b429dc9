"""Depth experiments start at the setpoint (issue 13): the vehicle's own depth hold (ALT_HOLD) takes it there, then
MANUAL and the relay; bounded in time, and safe when the pilot takes over or the user presses Ctrl-C."""

from __future__ import annotations

from pathlib import Path

import pytest

from selfosc_mav.axes import Axis
from selfosc_mav.errors import ExperimentAbort
from selfosc_mav.experiment.approach import APPROACH_TOL_M, approach_timeout_s
from selfosc_mav.experiment.plan import Envelope, ExperimentPlan
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_MANUAL, MODE_STABILIZE, Sample
from tests.support.fake_link import FakeLink, FakePlant


class HoldingFake(FakeLink):
    """A FakeLink whose ALT_HOLD holds the last depth target (a PD on depth, ±0.5 command) while the throttle
    stick is neutral; the plant: FALCON heave (paper Table 3: m 130 kg, k_w 200 N·s/m, δ 10 N) behind 400 N."""

    def __init__(self, depth_m: float, **kwargs: object) -> None:
        super().__init__(heave=FakePlant(alpha=130.0, k_lin=200.0, delta=10.0, full_scale=400.0, x0=-depth_m),
                         sample_rate_hz=100.0, armed=True, **kwargs)  # type: ignore[arg-type]
        self.interrupt_at_s: float | None = None

    def command(self, axis: Axis) -> float:
        targets = [value for _, kind, value in self.targets if kind == "depth_m"]
        if axis != "heave" or self.mode != MODE_ALT_HOLD or not targets or not self.armed:
            return super().command(axis)
        plant = self.plants[axis]
        u = 0.5 * (-targets[-1] - plant.x) - 0.5 * plant.v + 10.0 / 400.0  # on the height error −depth − x
        return max(-0.5, min(0.5, u))

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        if self.interrupt_at_s is not None and self.time_s >= self.interrupt_at_s:
            self.interrupt_at_s = None
            raise KeyboardInterrupt
        return super().next_sample(axis, timeout_s)


def plan(setpoint_depth_m: float = 5.0) -> ExperimentPlan:
    return ExperimentPlan(axis="heave", channel=3, relay=RelaySettings(hysteresis=0.1, amplitude=0.5),
                          setpoint=-setpoint_depth_m, settle_s=0.5, telemetry_rate_hz=100.0, max_duration_s=120.0,
                          envelope=Envelope(min_depth_m=1.0, max_depth_m=30.0))


def test_the_relay_starts_at_the_setpoint_after_the_depth_hold_took_it_there(tmp_path: Path) -> None:
    link = HoldingFake(depth_m=10.0)
    result = RelayExperiment(link, plan(), tmp_path / "r.json").run()
    record = result.record
    assert record.outcome == "complete"
    assert record.approach_s is not None and 0.0 < record.approach_s < approach_timeout_s(5.0, 120.0)
    # (it sank 2 cm during the 1 s rate check: FALCON is 10 N heavy)
    assert "took the vehicle from 10.02 m toward the setpoint 5.00 m" in record.notes[0]
    assert "reached it" in record.notes[0]
    # the relay began within the tolerance (plus the 0.5 s neutral settle's drift) of 5 m
    start = -record.value[record.relay_start_index]
    assert start == pytest.approx(5.0, abs=APPROACH_TOL_M + 0.1)
    assert {value for _, kind, value in link.targets if kind == "depth_m"} == {5.0}
    assert link.mode == MODE_MANUAL and link.was_released([3])
    assert RunRecord.load(tmp_path / "r.json").approach_s == record.approach_s


def test_already_at_the_setpoint_nothing_is_done() -> None:
    link = HoldingFake(depth_m=5.1)
    record = RelayExperiment(link, plan()).run().record
    assert record.approach_s is None and not link.targets


def test_a_hold_that_does_not_get_there_is_bounded() -> None:
    link = FakeLink(heave=FakePlant(alpha=130.0, k_lin=200.0, delta=10.0, full_scale=400.0, x0=-10.0),
                    sample_rate_hz=100.0, armed=True)  # no hold controller: ALT_HOLD does nothing here
    record = RelayExperiment(link, plan()).run().record
    # 5 s + 5.02 m at 0.25 m/s (from 10.02 m), and the sample that found it out
    assert approach_timeout_s(5.02, 120.0) <= record.approach_s <= approach_timeout_s(5.03, 120.0) + 0.01
    assert "did not get within 0.5 m in the time allowed: the relay starts from there" in record.notes[0]
    assert record.outcome == "complete"  # the relay drove it the rest of the way, as before


def test_a_pilot_mode_change_during_the_approach_is_theirs() -> None:
    link = HoldingFake(depth_m=10.0)
    link.inject_mode_change(at_time_s=link.time_s + 4.0, mode=MODE_STABILIZE)
    with pytest.raises(ExperimentAbort, match=r"depth approach aborted \(mode_changed\)") as caught:
        RelayExperiment(link, plan()).run()
    assert caught.value.reason == "mode_changed"
    assert link.mode == MODE_STABILIZE and link.was_released([3])


def test_ctrl_c_during_the_approach_leaves_the_vehicle_in_its_hold(tmp_path: Path) -> None:
    link = HoldingFake(depth_m=10.0)
    link.interrupt_at_s = link.time_s + 5.0
    with pytest.raises(KeyboardInterrupt):
        RelayExperiment(link, plan(), tmp_path / "r.json").run()
    assert link.mode == MODE_ALT_HOLD  # holding the setpoint depth, not MANUAL at zero thrust
    assert link.was_released([3])
    saved = RunRecord.load(tmp_path / "r.json")
    assert (saved.outcome, saved.abort_reason) == ("aborted", "interrupted")
