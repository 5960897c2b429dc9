"""The held link's status: heading, depth and rates from the vehicle's messages; a reboot reconnects."""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from selfosc_mav.axes import Axis
from selfosc_mav.link.base import Sample, VehicleLink
from selfosc_mav.service.status import RATE_WINDOW_S, LinkHolder, StampRate, gain_names
from tests.support.fake_link import FakeLink


class Msg:
    def __init__(self, mtype: str, **fields: Any) -> None:
        self.mtype = mtype
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self.mtype


class Transport:
    """What MavlinkLink.transport offers the status: a subscription to the vehicle's messages."""

    def __init__(self) -> None:
        self.messages: queue.Queue[Msg] = queue.Queue()

    @contextmanager
    def subscribe(self, types: Iterable[str]) -> Iterator[queue.Queue[Msg]]:
        yield self.messages


class SubscribedLink(FakeLink):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.transport = Transport()


@contextmanager
def holding(make: Callable[[], FakeLink], gains: bool = False) -> Iterator[tuple[LinkHolder, list[Any]]]:
    """A started LinkHolder over links from ``make`` (every one it connects, in ``links``), closed at the end."""
    links: list[Any] = []

    def factory() -> VehicleLink:
        links.append(make())
        return links[-1]

    holder = LinkHolder(factory, "fake:", gains=gains)
    holder.start()
    try:
        yield holder, links
    finally:
        holder.close()


def wait(check: Any, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline
        time.sleep(0.02)


def test_heading_depth_rates_and_a_reboot() -> None:
    with holding(lambda: SubscribedLink(armed=True)) as (holder, links):
        wait(lambda: holder.status()["link"]["connected"])
        messages = links[0].transport.messages
        for i in range(10):
            messages.put(Msg("ATTITUDE", yaw=-math.pi / 2, time_boot_ms=100_000 + 10 * i))
        messages.put(Msg("GLOBAL_POSITION_INT", relative_alt=-2500, time_boot_ms=100_100))  # mm, up positive
        wait(lambda: holder.status()["vehicle"]["depth_m"] is not None)
        vehicle = holder.status()["vehicle"]
        assert vehicle["heading_deg"] == pytest.approx(270.0)
        assert vehicle["depth_m"] == pytest.approx(2.5)
        # stamped 10 ms apart, arrived at once: the vehicle's 100 Hz, not a count of arrivals per host second
        assert vehicle["telemetry_hz"]["ATTITUDE"] == pytest.approx(100.0)
        assert holder.status()["link"]["reconnects"] == 0
        messages.put(Msg("ATTITUDE", yaw=0.0, time_boot_ms=900))  # vehicle time went back: it rebooted
        wait(lambda: holder.status()["link"]["reconnects"] == 1)
        wait(lambda: holder.status()["link"]["connected"])
        assert len(links) == 2 and links[0].link_dropped is False  # closed by us, not dropped


def test_no_reconnect_while_a_run_holds_the_link() -> None:
    with holding(lambda: FakeLink(armed=True)) as (holder, links):
        wait(lambda: holder.status()["link"]["connected"])
        with holder.using("run"):
            links[0].inject_link_drop()
            wait(lambda: not holder.status()["link"]["connected"])
            time.sleep(1.2)  # two polls
            assert len(links) == 1 and holder.status()["link"]["reconnects"] == 0
        wait(lambda: holder.status()["link"]["reconnects"] == 1)


def test_gain_names_of_each_dialect() -> None:
    assert gain_names("ipd")[:2] == ["IPD_YAW_KI", "IPD_YAW_KP"] and "IPD_Z_KD" in gain_names("ipd")
    assert "PSC_D_ACC_P" in gain_names("ardusub-4.7") and "PSC_ACCZ_P" not in gain_names("ardusub-4.7")
    assert "PSC_ACCZ_P" in gain_names("ardusub-4.6") and "ATC_RAT_YAW_P" in gain_names("ardusub-4.6")


def test_rate_is_measured_on_vehicle_time() -> None:
    """ATTITUDE at 50 Hz of vehicle time (20 ms stamps) under the simulator's --speedup 20: it arrives every
    1 ms of host time (1000 Hz on the wall clock); the rate shown is the vehicle's, as the rate pre-check's
    median spacing of vehicle stamps (link/telemetry.py measure_rate) reads it."""
    rate = StampRate()
    for i in range(1000):  # 1 s of host time, 20 s of vehicle time
        if i % 5 != 4:  # every fifth datagram lost: three spacings in four stay one send interval
            rate.add(host_s=i * 0.001, vehicle_s=100.0 + 0.020 * i)
    assert rate.rate_hz(now_s=1.0) == pytest.approx(50.0)
    rate.add(host_s=1.0, vehicle_s=100.0 + 0.020 * 998)  # a duplicate: counted once
    rate.add(host_s=1.0, vehicle_s=100.0 + 0.020 * 990)  # a late one (reordered): ignored
    assert rate.rate_hz(now_s=1.0) == pytest.approx(50.0)
    assert rate.rate_hz(now_s=1.0 + RATE_WINDOW_S + 0.01) == 0.0  # the stream stopped: nothing in the window


def test_rate_after_a_reboot_and_of_unstamped_messages() -> None:
    rate = StampRate()
    for i in range(20):
        rate.add(host_s=i * 0.01, vehicle_s=500.0 + 0.1 * i)  # 10 Hz
    for i in range(20):
        rate.add(host_s=0.2 + i * 0.01, vehicle_s=1.0 + 0.05 * i)  # rebooted (time back 500 s), now 20 Hz
    assert rate.rate_hz(now_s=0.4) == pytest.approx(20.0)
    heartbeat = StampRate()
    for i in range(3):
        heartbeat.add(host_s=10.0 + 0.5 * i, vehicle_s=None)  # HEARTBEAT has no stamp: host time, 2 Hz
    assert heartbeat.rate_hz(now_s=11.0) == pytest.approx(2.0)


def test_a_backlog_drained_at_once_keeps_its_rates() -> None:
    """The watch thread drains its subscription after a pause: the stamped messages keep their vehicle spacing,
    the unstamped HEARTBEAT the vehicle time it came at (the newest stamp before it), not a burst (on the
    bluerov2_heavy sim a backlog read HEARTBEAT 16870 Hz when spaced by the drain), and not the host's clock (the
    sim at --speedup 20 sends it 20 times a wall second)."""
    with holding(lambda: SubscribedLink(armed=True)) as (holder, links):
        wait(lambda: holder.status()["link"]["connected"])
        messages = links[0].transport.messages
        for i in range(5):  # 5 s of a vehicle, delivered in one go
            messages.put(Msg("HEARTBEAT", _timestamp=1000.0 + 0.05 * i))  # received 50 ms apart (20× speed)
            for j in range(10):
                messages.put(Msg("ATTITUDE", yaw=0.0, time_boot_ms=50_000 + 1000 * i + 100 * j))
        wait(lambda: messages.empty())
        time.sleep(0.3)  # the last batch taken
        rates = holder.status()["vehicle"]["telemetry_hz"]
        assert rates["HEARTBEAT"] == pytest.approx(1.0) and rates["ATTITUDE"] == pytest.approx(10.0), rates


class SlowGainsLink(SubscribedLink):
    """A vehicle whose parameter reads take 1.5 s (a dialect probe waiting for an absent parameter)."""

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0) -> Any:
        time.sleep(1.5)
        return super().read_params(names, timeout_s)


def test_the_status_keeps_moving_while_the_gains_are_read() -> None:
    with holding(lambda: SlowGainsLink(armed=True), gains=True) as (holder, links):
        wait(lambda: holder.user == "gains")
        links[0].transport.messages.put(Msg("ATTITUDE", yaw=-math.pi / 2, time_boot_ms=10_000))
        wait(lambda: holder.status()["vehicle"]["heading_deg"] is not None, timeout_s=1.0)
        assert holder.user == "gains"  # taken during the read, not after it
        wait(lambda: holder.dialect == "ipd")
        assert holder.user is None and "IPD_YAW_KI" in holder.gains
        with holder.using("run", timeout_s=1.0):  # the read gave the link back
            pass


def test_during_a_run_only_the_runs_message_has_a_rate() -> None:
    """The subscription closes while a run holds the link: the status shows the rate of the run's samples
    (depth: GLOBAL_POSITION_INT, in vehicle time) and no stale "ATTITUDE 0 Hz" of the messages it no longer sees."""
    with holding(lambda: SubscribedLink(armed=True)) as (holder, links):
        wait(lambda: holder.status()["link"]["connected"])
        for i in range(10):
            links[0].transport.messages.put(Msg("ATTITUDE", yaw=0.0, time_boot_ms=1000 + 10 * i))
        wait(lambda: holder.status()["vehicle"]["telemetry_hz"].get("ATTITUDE") == pytest.approx(100.0))
        with holder.using("run"):
            time.sleep(0.5)  # the watch sees the run and closes its subscription
            for i in range(20):
                holder.note_sample(Axis.HEAVE, Sample(time_s=5.0 + 0.005 * i, value=-2.0, rate=0.0))
            assert holder.status()["vehicle"]["telemetry_hz"] == {"GLOBAL_POSITION_INT": pytest.approx(200.0)}
