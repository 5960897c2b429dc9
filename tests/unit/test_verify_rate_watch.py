"""The verification step watches the measurement rate as the relay experiment does (issue 12: a router such as
MAVProxy with ``--streamrate 4`` may reset the stream rates at any time): it asks for the rate again when it
falls, and when it cannot be held it stops in the vehicle's hold, naming the cause."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.axes import Axis
from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.base import MODE_ALT_HOLD, Sample
from selfosc_mav.verify import StepGuard, VerificationAbort, verify_step_response
from tests.support.fake_link import FakeLink, FakePlant

#: MAVProxy's default --streamrate [Hz] (traces README "Companion through MAVProxy as a router").
ROUTER_HZ = 4.0


class RouterFake(FakeLink):
    """A FakeLink behind a router that resets every stream to 4 Hz once at ``reset_at_s`` (vehicle time), as
    REQUEST_DATA_STREAM(ALL) does on the firmware; with ``fight`` it resets again after each of our requests."""

    def __init__(self, reset_at_s: float, fight: bool = False, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.reset_at_s: float | None = reset_at_s
        self.fight = fight
        self.resets = 0

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        if self.reset_at_s is not None and self.time_s >= self.reset_at_s:
            self.reset_at_s = None
            self._reset()
        return super().next_sample(axis, timeout_s)

    def _reset(self) -> None:
        for message in ("ATTITUDE", "GLOBAL_POSITION_INT", "RC_CHANNELS"):
            self._rates[message] = ROUTER_HZ
        self.resets += 1

    def request_rate(self, message: str, rate_hz: float) -> None:
        super().request_rate(message, rate_hz)
        if self.fight and self.resets:
            self._reset()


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
