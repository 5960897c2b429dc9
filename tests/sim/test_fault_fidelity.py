"""What the fault tests of issue 10 need the simulator to get right, over real UDP: ArduSub's latched override
without an RC receiver, MANUAL_CONTROL → channels 1–6 and two GCSs on one sysid, a second GCS visible in
lock-step, and lock-step that keeps moving over a lossy, slow link."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from sim.testing import SimProcess
from tests.sim.conftest import Gcs
from tests.support.lossy_proxy import LossyProxy

ATTITUDE, RC_CHANNELS, SYS_STATUS = 30, 65, 1


def test_latch_keeps_the_last_value_after_release(start_sim: Callable[..., SimProcess],
                                                  gcs_factory: Callable[..., Gcs]) -> None:
    """ardusub-mavlink.md §3.2: no RC receiver ever seen → RC_Channel::update leaves radio_in alone, so a
    release with 0 (like an expiry) keeps the last override; the default `neutral` reads 1500."""
    for expiry, after in (("latch", 1700), ("neutral", 1500)):
        sim = start_sim("--override-expiry", expiry, "--speedup", "4")
        gcs = gcs_factory(sim.address)
        assert gcs.set_rate(RC_CHANNELS, 20).result == 0
        assert gcs.set_rate(ATTITUDE, 20).result == 0
        assert gcs.command(400, 1).result == 0
        gcs.override(ch4=1700)
        assert gcs.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1700) is not None
        gcs.override(ch4=0)
        time.sleep(0.3)
        gcs.drain()
        rc = [gcs.recv("RC_CHANNELS", 1.0).chan4_raw for _ in range(5)]
        assert rc == [after] * 5, expiry
        if expiry == "latch":  # MANUAL mode: the latched 1700 keeps turning the vehicle
            att = gcs.recv("ATTITUDE", 2.0)
            assert att.yawspeed > 0.5
        sim.stop()


def test_manual_control_channels_and_two_gcs_same_sysid(start_sim: Callable[..., SimProcess],
                                                        gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim()
    a = gcs_factory(sim.address)
    b = gcs_factory(sim.address)  # a second GCS, the same sysid 255 (a pilot's QGC beside the companion)
    assert a.set_rate(RC_CHANNELS, 20).result == 0
    # joystick.cpp: fixed channels; gain g = 0.5: ch4 = 1500 + 0.4·g·r, ch5/6 from x/y, ch3 = 1500 + 0.8·g·(z−500)
    b.mav.manual_control_send(1, 500, -1000, 750, -1000, 0)
    m = a.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1300)
    assert m is not None
    assert (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan5_raw, m.chan6_raw) == (1500, 1500, 1600, 1600, 1300)
    assert (m.chan7_raw, m.chan8_raw, m.chan9_raw, m.chan10_raw, m.chan11_raw) == (1500, 1500, 1100, 1100, 1100)
    a.override(ch4=1650)  # last writer wins per channel; the other channels keep b's values
    assert a.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1650 and m.chan5_raw == 1600) is not None
    b.override(ch4=1350)
    assert a.recv("RC_CHANNELS", 2, lambda m: m.chan4_raw == 1350) is not None


def test_second_gcs_shows_in_lockstep(start_sim: Callable[..., SimProcess],
                                      gcs_factory: Callable[..., Gcs]) -> None:
    """The companion answers every frame (ch4 1700, and a per-frame tag on ch3); a pilot on the same sysid sends
    ch4 1300 at ~20 Hz. Each pilot override acts in the next frame and shows in its RC_CHANNELS, and it does not
    answer frames: the companion's reply to frame k still acts in frame k + 1 (before, a pilot override counted
    as the reply, the frame went on without the companion's, and from then on each reply acted a frame late)."""
    sim = start_sim("--lockstep", "--lockstep-fallback", "0.5")
    comp = gcs_factory(sim.address)
    pilot = gcs_factory(sim.address)
    assert comp.set_rate(ATTITUDE, 50).result == 0
    assert comp.set_rate(RC_CHANNELS, 50).result == 0
    comp.override(ch4=1700)
    seen: list[int] = []
    tags: dict[int, int] = {}  # frame time_boot_ms → ch3 tag sent in reply to it
    late = on_time = 0
    pilot_sent = 0
    next_pilot = time.monotonic()
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        m = comp.recv(["RC_CHANNELS", "ATTITUDE"], 1.0)
        assert m is not None
        if m.get_type() == "RC_CHANNELS":
            seen.append(m.chan4_raw)
            prev = tags.get(m.time_boot_ms - 20)  # the previous 50 Hz frame
            if prev is not None:
                on_time += m.chan3_raw == prev
                late += m.chan3_raw != prev
            tag = 1100 + len(tags) % 700
            tags[m.time_boot_ms] = tag
            comp.override(ch4=1700, ch3=tag)
        if time.monotonic() >= next_pilot:
            pilot.override(ch4=1300)
            pilot_sent += 1
            next_pilot += 0.05
    shown = seen.count(1300)
    assert pilot_sent >= 20 and seen.count(1700) > shown
    assert shown >= 0.5 * pilot_sent  # each pilot datagram is seen (a few may share a frame)
    # the loop delay stays one frame: a reply later than the fallback (a starved test process) may act late
    assert on_time > 100 and late <= 0.02 * on_time


def _answer_frames(gcs: Gcs, wall_s: float) -> tuple[float, int]:
    """Answer every ATTITUDE with one override for ``wall_s``; returns (vehicle seconds advanced, answers)."""
    first = last = None
    n = 0
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = gcs.recv("ATTITUDE", 0.5)
        if m is None:
            continue
        first = m.time_boot_ms if first is None else first
        last = m.time_boot_ms
        gcs.override(ch4=1600)
        n += 1
    assert first is not None and last is not None
    return (last - first) / 1000.0, n


def _lossy_run(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs], sim_args: list[str],
               loss: float, latency_s: float, jitter_s: float, wall_s: float) -> tuple[float, int, int]:
    sim = start_sim("--lockstep", *sim_args)
    with LossyProxy(sim.address, loss=loss, latency_s=latency_s, jitter_s=jitter_s, seed=5) as proxy:
        gcs = gcs_factory(proxy.address)
        for _ in range(5):  # commands may be lost on the way: retry
            ack = gcs.set_rate(ATTITUDE, 50)
            if ack is not None:
                break
        gcs.override(ch4=1600)
        vehicle_s, answers = _answer_frames(gcs, wall_s)
        gcs.override(ch4=0)
    sim.stop()
    log = sim.stderr_text()
    fallbacks = int(log.split("'lockstep_fallbacks': ")[1].split(",")[0].rstrip("}")) if "lockstep_f" in log else 0
    return vehicle_s, answers, fallbacks


def test_strict_lockstep_under_loss_costs_one_fallback_per_lost_frame(
        start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    """20 % loss each way, no latency: 1 − 0.8² = 36 % of frames lose the frame or its reply and wait the
    fallback (here 50 ms); the others go at loopback speed. So vehicle time keeps moving, at a bounded cost."""
    vehicle_s, answers, fallbacks = _lossy_run(start_sim, gcs_factory, ["--lockstep-fallback", "0.05"],
                                               0.2, 0.0, 0.0, 3.0)
    frames = round(vehicle_s / 0.02) + 1  # 50 Hz frames
    assert vehicle_s > 0.8  # ≥ 0.27 s of vehicle time per wall second even on a loaded machine
    assert 0.2 * frames < fallbacks < 0.55 * frames  # ≈ 36 % of frames
    assert answers < frames


def test_windowed_lockstep_keeps_real_time_over_a_slow_lossy_link(
        start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    """20 % loss + 150 ± 30 ms each way (the issue's target link). Strict lock-step waits for a late reply (or
    the fallback) at every frame: measured ≈ 0.4× real time at 50 Hz frames. With a window of 64 frames, paced
    at --speedup 1, vehicle time keeps up with the wall clock (measured 1.0×): lost frames and replies only
    expire from the window, ≈ 36 % of frames (1 − 0.8²)."""
    strict_s, _, _ = _lossy_run(start_sim, gcs_factory, [], 0.2, 0.15, 0.03, 3.0)
    windowed_s, answers, fallbacks = _lossy_run(start_sim, gcs_factory, ["--lockstep-window", "64", "--speedup", "1"],
                                                0.2, 0.15, 0.03, 3.0)
    span = 3.0 - 0.5  # the first frames arrive after a round trip
    assert windowed_s > 0.7 * span
    assert strict_s < 0.6 * windowed_s
    frames = windowed_s / 0.02
    assert answers > 0.5 * frames and 0.15 * frames < fallbacks < 0.6 * frames
    assert math.isfinite(windowed_s)
