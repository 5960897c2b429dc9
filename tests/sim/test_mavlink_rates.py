"""Telemetry rates (reference §5.3): defaults, SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM, vehicle-time stamps."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from sim.testing import SimProcess
from tests.sim.conftest import Gcs

ATTITUDE, GPI, VFR_HUD, RC_CHANNELS, SP2 = 30, 33, 74, 65, 137


def _measure(gcs: Gcs, types: list[str], wall_s: float) -> dict[str, float]:
    """Rate per message type [Hz of vehicle time], from time_boot_ms (VFR_HUD: by ATTITUDE's clock)."""
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    n: dict[str, int] = {}
    clock = 0
    gcs.drain()
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = gcs.recv([*types, "ATTITUDE"], 0.2)
        if m is None:
            continue
        t = m.get_type()
        stamp = getattr(m, "time_boot_ms", None)
        if stamp is not None:
            clock = stamp
        if t not in types:
            continue
        stamp = stamp if stamp is not None else clock
        first.setdefault(t, stamp)
        last[t] = stamp
        n[t] = n.get(t, 0) + 1
    return {t: (n[t] - 1) / ((last[t] - first[t]) / 1000.0) for t in n if n[t] > 2 and last[t] > first[t]}


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_default_rates_like_ardusub(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--speedup", "4")
    gcs = gcs_factory(sim.address)
    rates = _measure(gcs, ["ATTITUDE", "GLOBAL_POSITION_INT", "SCALED_PRESSURE2", "RC_CHANNELS"], 2.0)
    for name, hz in (("ATTITUDE", 10), ("GLOBAL_POSITION_INT", 3), ("SCALED_PRESSURE2", 2), ("RC_CHANNELS", 2)):
        assert abs(rates[name] - hz) <= 0.1 * hz, (name, rates)


def test_set_message_interval_and_request_data_stream(start_sim: Callable[..., SimProcess],
                                                      gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--speedup", "2")  # modest message load, so a starved reader does not drop packets
    gcs = gcs_factory(sim.address)
    for msg_id, hz in ((ATTITUDE, 50), (GPI, 25), (SP2, 40)):
        assert gcs.set_rate(msg_id, hz).result == 0
    gcs.mav.request_data_stream_send(1, 1, 3, 8, 1)  # RC_CHANNELS stream at 8 Hz (no ACK)
    rates = _measure(gcs, ["ATTITUDE", "GLOBAL_POSITION_INT", "SCALED_PRESSURE2", "RC_CHANNELS"], 2.0)
    for name, hz in (("ATTITUDE", 50), ("GLOBAL_POSITION_INT", 25), ("SCALED_PRESSURE2", 40),
                     ("RC_CHANNELS", 8)):
        assert abs(rates[name] - hz) <= 0.1 * hz, (name, rates)
    assert gcs.command(511, GPI, -1).result == 0  # −1: off
    assert gcs.command(511, 9999, 1000).result == 4  # a message this vehicle does not have
    gcs.drain(0.2)
    assert gcs.recv("GLOBAL_POSITION_INT", 0.5) is None
    assert gcs.command(511, GPI, 0).result == 0  # 0: back to the stream default (3 Hz)
    assert gcs.recv("GLOBAL_POSITION_INT", 1.0) is not None
    gcs.mav.command_long_send(1, 1, 510, 0, ATTITUDE, 0, 0, 0, 0, 0, 0)
    mi = gcs.recv("MESSAGE_INTERVAL", 2)
    assert mi is not None and mi.interval_us == 20000


def test_timestamps_are_vehicle_time(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--speedup", "10")
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(ATTITUDE, 50).result == 0
    a = gcs.recv("ATTITUDE", 2)
    t0 = time.monotonic()
    time.sleep(1.0)
    gcs.drain()
    b = gcs.recv("ATTITUDE", 2)
    ratio = (b.time_boot_ms - a.time_boot_ms) / 1000.0 / (time.monotonic() - t0)
    assert 8.0 < ratio < 11.0
    st = gcs.recv("SYSTEM_TIME", 3)
    assert st is not None and st.time_boot_ms > 0


def test_speedup_20_keeps_up_with_200_hz(start_sim: Callable[..., SimProcess],
                                         gcs_factory: Callable[..., Gcs]) -> None:
    """200 Hz GLOBAL_POSITION_INT at 20× real time, each sample answered by an override: no overruns."""
    sim = start_sim("--speedup", "20")
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(GPI, 200).result == 0
    assert gcs.command(400, 1).result == 0
    gcs.drain()
    stamps = []
    cpu0 = _cpu_s(sim.pid)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        m = gcs.recv("GLOBAL_POSITION_INT", 0.5)
        if m is None:
            continue
        stamps.append(m.time_boot_ms)
        gcs.override(ch3=1500)
    cpu_s = _cpu_s(sim.pid) - cpu0
    # (how many samples this Python reader kept up with is its own business, not the sim's)
    assert len(stamps) > 100
    # capacity, independent of how loaded the machine is: CPU seconds per vehicle second, times 20, is the
    # share of one core that 20× real time with 200 Hz samples and their replies needs
    needed = cpu_s / ((stamps[-1] - stamps[0]) / 1000.0) * 20
    print(f"sim needs {needed:.2f} core for 20x with 200 Hz samples answered")
    assert needed < 0.8, needed
    idle = os.getloadavg()[0] < (os.cpu_count() or 1)
    gcs.mav.command_long_send(1, 1, 512, 0, 1, 0, 0, 0, 0, 0, 0)
    status = gcs.recv("SYS_STATUS", 2)
    # overruns: times the sim's pacing fell 0.25 s behind the wall clock: 0 on an idle 2-core machine. When
    # other processes keep both cores busy the sim can be starved whatever its cost, so only check then.
    if idle:
        assert status.errors_count4 <= 1
    # and vehicle time kept pace: a fresh sample (reader's backlog drained) against wall time
    assert gcs.set_rate(GPI, 10).result == 0
    gcs.drain(0.2)
    fresh = gcs.recv("GLOBAL_POSITION_INT", 1.0)
    if idle:
        assert (fresh.time_boot_ms - stamps[0]) / 1000.0 / (time.monotonic() - t0) > 0.85 * 20
