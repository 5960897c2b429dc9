"""The verification step holds a neutral RC override only against the lock-step simulator (verify.holds_neutral).

On a vehicle our override would take the stepped channel from the pilot (ArduSub's RC_CHANNELS_OVERRIDE and a
joystick's MANUAL_CONTROL write the same override slots, the latest winning; an RC receiver's stick would not
act nor show in RC_CHANNELS): the step sends none there, and the pilot's stick still stops it.
"""

from __future__ import annotations

import math

import pytest

from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.base import PWM_NEUTRAL_US
from selfosc_mav.verify import StepGuard, VerificationAbort, holds_neutral, verify_step_response
from tests.support.fake_link import FakeLink, FakePlant
from tests.support.flaky_link import FlakyLink
from tests.support.traces import load_closedloop, traces_dir


def _step(link: FakeLink) -> float:
    guard = StepGuard(channel=4, telemetry_rate_hz=50.0)
    return verify_step_response(link, "yaw", model_function("bessel", 1.5), math.radians(30.0), 8.0, 0.05,
                                guard=guard).nise


def test_a_vehicle_gets_no_override_during_the_step() -> None:
    link = FakeLink(yaw=FakePlant(alpha=1.0, k_lin=3.0), armed=True, sample_rate_hz=50.0, lockstep=False)
    assert not holds_neutral(link)
    _step(link)
    assert link.overrides == []  # not one RC_CHANNELS_OVERRIDE: the channel stays the pilot's


def test_the_lockstep_simulator_gets_neutral_at_every_sample() -> None:
    link = FakeLink(yaw=FakePlant(alpha=1.0, k_lin=3.0), armed=True, sample_rate_hz=50.0, lockstep=True)
    assert holds_neutral(link)
    _step(link)
    held = [o for o in link.overrides if o.channels.get(4) == PWM_NEUTRAL_US]
    # 2 s settling + 8 s step at 50 Hz: one answer per sample (plus the first neutral and the release's)
    assert len(held) >= 50 * 10
    assert link.overrides[-1].channels == {4: 0}  # released at the end


def test_a_link_that_cannot_tell_is_taken_for_a_vehicle() -> None:
    class Plain:
        pass

    assert not holds_neutral(Plain())  # type: ignore[arg-type]


def test_on_a_vehicle_the_pilots_stick_still_stops_the_step() -> None:
    # FlakyLink.stick: RC_CHANNELS shows the pilot's RC 4 = 1700 µs from vehicle time 3 s (1 s into the step)
    link = FlakyLink(yaw=FakePlant(alpha=1.0, k_lin=3.0), armed=True, sample_rate_hz=50.0, lockstep=False)
    link.stick = (link.time_s + 3.0, 4, 1700)
    with pytest.raises(VerificationAbort) as caught:
        _step(link)
    assert caught.value.reason == "pilot" and "RC 4 reads 1700 µs" in str(caught.value)
    assert link.overrides == []


@pytest.mark.skipif(traces_dir() is None, reason="../shared/ardusub-sitl-traces not beside the checkout")
def test_the_firmware_hold_takes_the_joystick_when_nothing_overrides_its_channel() -> None:
    """ArduSub V4.7.0-dev SITL, closedloop/defaults: in ALT_HOLD with every override released (rc_sent_ch4 0), a
    GCS joystick's MANUAL_CONTROL r = ±500 turned the vehicle (yaw rate +0.44 / −0.51 rad/s at the end of the
    1 s push, servo 1-4 off neutral): what the pilot keeps during a verification step that holds no override."""
    rows = load_closedloop("defaults")
    for phase, sign in (("gcs_joystick_yaw_r+500", 1.0), ("gcs_joystick_yaw_r-500", -1.0)):
        sel = [r for r in rows if r["phase"] == phase]
        assert sel and all(r["mode"] == "2" and r["rc_sent_ch4"] == "0" for r in sel)  # ALT_HOLD, no override
        assert sign * float(sel[-1]["yawspeed_rad_s"]) > 0.4  # trace: +0.4435 / −0.5137 rad/s
        assert abs(int(sel[-1]["servo1_us"]) - 1500) > 50  # trace: 1566 / 1423 µs
