"""RC_CHANNELS_OVERRIDE and MANUAL_CONTROL semantics (reference §3, §4.3) against a running sim."""

from __future__ import annotations

import math
from collections.abc import Callable

from sim.testing import SimProcess
from tests.sim.conftest import Gcs

RC_CHANNELS = 65
SERVO_OUTPUT_RAW = 36
ATTITUDE = 30


def _rc(gcs: Gcs, ch: int, value: int, timeout: float = 2.0) -> bool:
    return gcs.recv("RC_CHANNELS", timeout, lambda m: getattr(m, f"chan{ch}_raw") == value) is not None


def test_override_rules(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--speedup", "2")
    gcs = gcs_factory(sim.address)
    intruder = gcs_factory(sim.address, sysid=42)
    assert gcs.set_rate(RC_CHANNELS, 20).result == 0
    intruder.override(ch4=1700)  # wrong sysid: silently dropped
    assert not _rc(gcs, 4, 1700, 0.5)
    gcs.override(ch4=1700)
    assert _rc(gcs, 4, 1700)
    gcs.override(ch3=1600)  # 65535 elsewhere: ch4 keeps its override
    assert gcs.recv("RC_CHANNELS", 2, lambda m: m.chan3_raw == 1600 and m.chan4_raw == 1700) is not None
    gcs.override(ch4=0)  # 0 releases (to neutral: no RC receiver in the sim)
    assert gcs.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1500 and m.chan3_raw == 1600) is not None
    gcs.override(ch4=5000)  # out of range: rejected, nothing changes
    assert not _rc(gcs, 4, 5000, 0.3)
    gcs.override(ch10=1234)  # channels 9-18: 0/65535 ignore, 65534 releases
    assert _rc(gcs, 10, 1234)
    gcs.override(ch10=0)
    assert _rc(gcs, 10, 1234, 0.3) and not _rc(gcs, 10, 0, 0.3)
    gcs.override(ch10=65534)
    assert _rc(gcs, 10, 0)


def test_override_expires_after_rc_override_time(start_sim: Callable[..., SimProcess],
                                                 gcs_factory: Callable[..., Gcs]) -> None:
    for expiry, after in (("neutral", 1500), ("latch", 1600)):
        sim = start_sim("--override-expiry", expiry)
        gcs = gcs_factory(sim.address)
        assert gcs.set_rate(RC_CHANNELS, 20).result == 0
        assert gcs.set_param("RC_OVERRIDE_TIME", 0.4).param_value > 0.39
        gcs.override(ch3=1600)
        assert _rc(gcs, 3, 1600)
        # heartbeats keep going (recv pumps them) but no more overrides
        assert _rc(gcs, 3, after, 2.0), expiry
        if expiry == "latch":
            assert gcs.recv("RC_CHANNELS", 0.5, lambda m: m.chan3_raw != 1600) is None


def test_manual_control_mapping(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim()
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(RC_CHANNELS, 20).result == 0
    # gain 0.5: yaw ch4 = 1500 + 0.4·0.5·r, throttle ch3 = 1500 + 0.8·0.5·(z − 500)
    gcs.mav.manual_control_send(1, 0, 0, 1000, 1000, 0)
    assert gcs.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1700 and m.chan3_raw == 1700) is not None
    gcs.mav.manual_control_send(1, -1000, 0, 0, -500, 0)
    assert gcs.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1400 and m.chan3_raw == 1300
                    and m.chan5_raw == 1300) is not None
    gcs.mav.manual_control_send(7, 0, 0, 500, 1000, 0)  # wrong target system: ignored
    assert gcs.recv("RC_CHANNELS", 0.4, lambda m: m.chan4_raw == 1700) is None


def test_manual_thrust_only_when_armed(start_sim: Callable[..., SimProcess],
                                       gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--profile", "falcon", "--speedup", "4")
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(ATTITUDE, 20).result == 0
    assert gcs.set_rate(SERVO_OUTPUT_RAW, 20).result == 0
    gcs.override(ch4=1700)  # u = 0.5 → 300 N·m
    servo = gcs.recv("SERVO_OUTPUT_RAW", 2)
    assert servo.servo1_raw == 1500 and servo.servo2_raw == 1500
    assert gcs.recv("ATTITUDE", 1.0, lambda m: abs(m.yawspeed) > 1e-6) is None  # disarmed: motors off
    assert gcs.command(400, 1).result == 0
    # MANUAL: yaw command passes straight to the horizontal thrusters (1500 ± 200)
    servo = gcs.recv("SERVO_OUTPUT_RAW", 2, lambda m: m.servo1_raw != 1500)
    assert (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw) == (1700, 1300, 1300, 1700)
    r_inf = (-300 + math.sqrt(300**2 + 4 * 10 * 300)) / 20  # 300 r + 10 r² = 300 (paper eq. 15, Table 1)
    att = gcs.recv("ATTITUDE", 5, lambda m: abs(m.yawspeed - r_inf) < 1e-3 * r_inf)
    assert att is not None
    for _ in range(10):  # keep the override alive while reading
        gcs.override(ch4=1700)
        gcs.recv("ATTITUDE", 0.1)
    gcs.override(ch4=1500)
    assert gcs.command(400, 0).result == 0
    assert gcs.recv("SERVO_OUTPUT_RAW", 2, lambda m: m.servo1_raw == 1500) is not None


def test_command_latency_delays_the_override_in_vehicle_time(start_sim: Callable[..., SimProcess],
                                                             gcs_factory: Callable[..., Gcs]) -> None:
    """--command-latency-s 0.3: an override shows in RC_CHANNELS (and acts) 0.3 s of vehicle time after it
    arrives; the first report after arrival still shows the old value."""
    sim = start_sim("--command-latency-s", "0.3")
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(RC_CHANNELS, 50).result == 0
    before = gcs.recv("RC_CHANNELS", 2)
    assert before is not None and before.chan4_raw == 1500
    gcs.override(ch4=1700)
    sent_ms = gcs.recv("RC_CHANNELS", 2).time_boot_ms  # a report stamped after the override went out
    applied = gcs.recv("RC_CHANNELS", 3, lambda m: m.chan4_raw == 1700)
    assert applied is not None
    # the report stream is 20 ms apart; the override arrived before ``sent_ms`` (UDP on loopback)
    assert 0.3 - 0.06 <= (applied.time_boot_ms - sent_ms) / 1000.0 <= 0.3 + 0.03


def test_command_latency_out_of_range_is_refused() -> None:
    from sim.cli import main

    assert main(["--command-latency-s", "5"]) == 2
