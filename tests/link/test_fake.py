"""FakeLink: plant, time, state machine, parameters and every fault hook."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.errors import CommandRejectedError, LinkError, LinkTimeoutError, ParameterError
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_GUIDED, MODE_MANUAL, MODE_STABILIZE, VehicleLink
from selfosc_mav.link.override import OverrideSession
from selfosc_mav.link.params import PARAM_ALIASES, read_param_any
from tests.support.fake_link import FakeLink, FakePlant

pytestmark = pytest.mark.timeout(10)


def armed_link(**kw: object) -> FakeLink:
    link = FakeLink(**kw)  # type: ignore[arg-type]
    link.arm()
    return link


def test_is_a_vehicle_link() -> None:
    assert isinstance(FakeLink(), VehicleLink)


def test_time_advances_per_sample_and_rate_request() -> None:
    link = FakeLink(sample_rate_hz=50.0, start_time_s=10.0)
    times = [link.next_sample("yaw", 1.0).time_s for _ in range(3)]
    assert times == pytest.approx([10.02, 10.04, 10.06])
    link.request_rate("ATTITUDE", 100.0)
    assert link.next_sample("yaw", 1.0).time_s == pytest.approx(10.07)
    assert link.measure_rate("ATTITUDE", 1.0) == 100.0
    assert link.time_s == pytest.approx(11.07)
    assert link.rate_requests == [("ATTITUDE", 100.0, "SET_MESSAGE_INTERVAL")]
    assert link.flush_samples("yaw") == 0


def test_yaw_plant_reaches_linear_terminal_rate_and_wraps() -> None:
    # α ψ̈ + k ψ̇ = F·u  →  ψ̇ → F·u/k = 20·0.5/10 = 1 rad/s, time constant α/k = 0.5 s
    link = armed_link(yaw=FakePlant(alpha=5.0, k_lin=10.0, full_scale=20.0), sample_rate_hz=100.0)
    link.send_override({4: 1700})  # u = +0.5, yaw right
    samples = [link.next_sample("yaw", 1.0) for _ in range(500)]
    assert samples[-1].rate == pytest.approx(1.0, rel=1e-3)
    assert samples[49].rate == pytest.approx(1.0 - math.exp(-1.0), rel=0.01)
    assert all(-math.pi < s.value <= math.pi for s in samples)
    assert link.plants["yaw"].x > math.pi  # unwrapped internally


def test_quadratic_drag_and_bias() -> None:
    # k_quad v|v| + δ = F u  →  v = sqrt((F u − δ)/k_quad) = sqrt((10 − 2)/2) = 2
    link = armed_link(heave=FakePlant(alpha=1.0, k_lin=0.0, k_quad=2.0, delta=2.0, full_scale=10.0, x0=-5.0))
    link.send_override({3: 1900})
    for _ in range(500):
        s = link.next_sample("heave", 1.0)
    assert s.rate == pytest.approx(2.0, rel=1e-3)
    assert s.value > -5.0  # up positive: height rises


def test_heave_up_positive_and_bias_sinks_with_neutral() -> None:
    link = armed_link(heave=FakePlant(delta=1.0, x0=-2.0))
    for _ in range(50):
        s = link.next_sample("heave", 1.0)
    assert s.value < -2.0 and s.rate < 0  # δ > 0 sinks (contracts.md)


def test_no_thrust_while_disarmed_and_command_acts_one_sample_later() -> None:
    link = FakeLink(yaw=FakePlant(alpha=1.0, k_lin=1.0, full_scale=1.0))
    link.send_override({4: 1900})
    assert link.next_sample("yaw", 1.0).rate == 0.0  # disarmed
    link.arm()
    link.send_override({4: 1500})
    s0 = link.next_sample("yaw", 1.0)
    link.send_override({4: 1900})  # decision on s0 ...
    assert s0.rate == 0.0
    assert link.next_sample("yaw", 1.0).rate > 0.0  # ... acts during the next sample interval


def test_modes_and_arming() -> None:
    link = FakeLink()
    st = link.status()
    assert st.custom_mode == MODE_MANUAL and not st.armed
    link.set_mode(MODE_ALT_HOLD)
    link.arm()
    assert link.status().armed and link.status().custom_mode == MODE_ALT_HOLD
    with pytest.raises(CommandRejectedError, match="MAV_RESULT_FAILED"):
        link.set_mode(MODE_GUIDED)  # needs position
    with pytest.raises(CommandRejectedError):
        link.set_mode(42)
    FakeLink(has_position=True).set_mode(MODE_GUIDED)
    link.inject_mode_refusal(MODE_STABILIZE)
    with pytest.raises(CommandRejectedError):
        link.set_mode(MODE_STABILIZE)
    link.disarm()
    link.inject_arm_refusal("PreArm: leak detected")
    with pytest.raises(CommandRejectedError, match="PreArm: leak detected"):
        link.arm()


def test_link_drop_after_samples() -> None:
    link = armed_link()
    link.inject_link_drop(after_samples=5)
    with OverrideSession(link, [4]) as s, pytest.raises(LinkTimeoutError):
        for _ in range(10):
            s.answer(link.next_sample("yaw", 1.0), {4: 1600})
    assert link.samples_emitted == 5
    assert link.link_dropped
    with pytest.raises(LinkTimeoutError):
        link.status()
    with pytest.raises(LinkTimeoutError):
        link.read_param("SYSID_MYGCS")
    assert link.was_released([4])  # release attempted (recorded undelivered), never raised
    assert not link.overrides[-1].delivered


def test_link_drop_at_time_and_now() -> None:
    link = FakeLink(sample_rate_hz=10.0)
    link.inject_link_drop(at_time_s=1.0)
    n = 0
    with pytest.raises(LinkTimeoutError):
        while True:
            link.next_sample("heave", 1.0)
            n += 1
    assert n == 10 and link.time_s == pytest.approx(1.0)
    other = FakeLink()
    other.inject_link_drop()
    with pytest.raises(LinkTimeoutError):
        other.next_sample("yaw", 1.0)


def test_pilot_mode_change_and_disarm_at_time() -> None:
    link = armed_link(sample_rate_hz=10.0)
    link.inject_mode_change(at_time_s=0.5, mode=MODE_ALT_HOLD)
    link.inject_disarm(at_time_s=1.0)
    seen = []
    for _ in range(12):
        s = link.next_sample("yaw", 1.0)
        st = link.status()
        seen.append((round(s.time_s, 1), st.custom_mode, st.armed))
    assert (0.4, MODE_MANUAL, True) in seen and (0.5, MODE_ALT_HOLD, True) in seen
    assert (0.9, MODE_ALT_HOLD, True) in seen and (1.0, MODE_ALT_HOLD, False) in seen


def test_telemetry_rate_limit() -> None:
    link = FakeLink()
    link.inject_telemetry_rate_limit(20.0)
    link.request_rate("GLOBAL_POSITION_INT", 50.0)
    assert link.measure_rate("GLOBAL_POSITION_INT", 1.0) == 20.0
    t0 = link.time_s
    assert link.next_sample("heave", 1.0).time_s == pytest.approx(t0 + 0.05)
    link.inject_rate_request_unanswered()
    link.request_rate("ATTITUDE", 50.0)
    assert link.rate_requests[-1][2] == "REQUEST_DATA_STREAM"


def test_params_read_write_verify() -> None:
    link = FakeLink()
    assert link.read_param("SYSID_MYGCS") == 255
    all_params = link.read_all_params()
    assert all_params["RC_OVERRIDE_TIME"] == 3.0
    stored = link.write_param("IPD_YAW_KP", 0.1)
    assert stored == pytest.approx(0.1, rel=1e-7) and stored != 0.1  # float32
    assert link.read_param("IPD_YAW_KP") == stored
    assert link.write_param("FS_GCS_ENABLE", 0) == 0.0
    with pytest.raises(ParameterError, match="integer parameter"):
        link.write_param("FS_GCS_ENABLE", 0.5)
    with pytest.raises(ParameterError, match="vehicle has no parameter NOPE"):
        link.read_param("NOPE")


def test_param_faults() -> None:
    link = FakeLink()
    link.inject_param_no_echo("IPD_YAW_KI")
    with pytest.raises(ParameterError) as err:
        link.write_param("IPD_YAW_KI", 0.5, retries=2)
    assert "IPD_YAW_KI" in str(err.value) and "sent 0.5" in str(err.value) and "no echo" in str(err.value)
    assert len([w for w in link.param_writes if w.name == "IPD_YAW_KI"]) == 3
    assert link.params["IPD_YAW_KI"] == 0.0  # not stored

    link.inject_param_echo("IPD_YAW_KD", 0.25)
    with pytest.raises(ParameterError, match=r"vehicle stored 0\.25"):
        link.write_param("IPD_YAW_KD", 0.75)

    link.inject_param_missing("SYSID_MYGCS")
    with pytest.raises(ParameterError):
        link.read_param("SYSID_MYGCS")
    assert "SYSID_MYGCS" not in link.read_all_params()
    with pytest.raises(ParameterError, match="no echo"):
        link.write_param("SYSID_MYGCS", 255)


def test_param_lookup_by_several_names() -> None:
    link = FakeLink(params={"MAV_GCS_SYSID": 255, "X": 1.0}, int_params={"MAV_GCS_SYSID"})
    assert read_param_any(link, PARAM_ALIASES["gcs_sysid"]) == ("MAV_GCS_SYSID", 255.0)
    old = FakeLink()
    assert read_param_any(old, PARAM_ALIASES["gcs_sysid"]) == ("SYSID_MYGCS", 255.0)
    with pytest.raises(ParameterError, match="none of the parameters"):
        read_param_any(old, ("A", "B"))


def test_close_releases_held_and_refuses_use() -> None:
    link = armed_link()
    link.send_override({3: 1400, 4: 1600})
    assert link.held_overrides == {3: 1400, 4: 1600}
    link.close()
    assert link.was_released([3, 4]) and link.held_overrides == {}
    with pytest.raises(LinkError):
        link.next_sample("yaw", 1.0)
    link.close()


def test_targets_recorded_and_noise_deterministic() -> None:
    link = FakeLink()
    link.set_heading_target(1.0)
    link.set_depth_target(3.0)
    assert [t[1:] for t in link.targets] == [("heading_rad", 1.0), ("depth_m", 3.0)]
    a = FakeLink(yaw=FakePlant(noise_std=0.01), seed=3)
    b = FakeLink(yaw=FakePlant(noise_std=0.01), seed=3)
    assert [a.next_sample("yaw", 1).value for _ in range(5)] == [b.next_sample("yaw", 1).value for _ in range(5)]


def test_fake_parameter_semantics_match_the_real_link() -> None:
    """Missing (PARAM_ERROR) vs unanswered (timeout) vs no echo, and param_presence over them."""
    from selfosc_mav.errors import ParameterMissingError, ParameterTimeoutError
    from selfosc_mav.link.params import param_presence, read_param_any

    link = FakeLink()
    link.inject_param_missing("PSC_POSZ_P")
    link.inject_param_unanswered("IPD_YAW_KP")
    with pytest.raises(ParameterMissingError):
        link.read_param("PSC_POSZ_P")
    with pytest.raises(ParameterTimeoutError) as err:
        link.read_param("IPD_YAW_KP")
    assert not isinstance(err.value, ParameterMissingError)
    # the unanswered name is decided by the full list (present), the PARAM_ERROR one is missing
    assert param_presence(link, ["IPD_YAW_KP", "PSC_POSZ_P", "NOPE"], timeout_s=5.0) == {
        "IPD_YAW_KP": True,
        "PSC_POSZ_P": False,
        "NOPE": False,
    }
    assert read_param_any(link, ["MAV_GCS_SYSID", "SYSID_MYGCS"]) == ("SYSID_MYGCS", 255.0)
    link.inject_param_no_echo("ATC_RAT_YAW_P")
    with pytest.raises(ParameterTimeoutError, match="may or may not have been applied"):
        link.write_param("ATC_RAT_YAW_P", 0.2)


def test_read_params_answers_values_errors_and_silence_like_the_real_link() -> None:
    """read_params (the VehicleLink bulk read): answered → values, missing → PARAM_ERROR 1, unanswered → listed."""
    link = FakeLink()
    link.inject_param_missing("PSC_POSZ_P")
    link.inject_param_unanswered("IPD_YAW_KP")
    reads = link.read_params(["SYSID_MYGCS", "PSC_POSZ_P", "IPD_YAW_KP", "NOPE", "SYSID_MYGCS"])
    assert reads.values == {"SYSID_MYGCS": 255.0}
    assert reads.errors == {"PSC_POSZ_P": 1, "NOPE": 1}
    assert reads.unanswered == ["IPD_YAW_KP"]
    assert reads.requests == 4  # each name once
    with pytest.raises(ValueError, match=r"1\.\.16 characters"):
        link.read_params(["X" * 17])
    link.inject_link_drop()
    with pytest.raises(LinkTimeoutError):
        link.read_params(["SYSID_MYGCS"])


def test_fake_release_outcome() -> None:
    link = FakeLink()
    link.send_override({4: 1700})
    assert link.release_override([4]) is True
    link.inject_release_unconfirmed()
    assert link.release_override([4]) is False
    dropped = FakeLink()
    dropped.inject_link_drop()
    assert dropped.release_override([4]) is False
    assert link.release_outcomes == [True, False] and link.was_released([4])
