"""OverrideKeeper / OverrideSession / wire encoding, without sockets (injected clock and sender)."""

from __future__ import annotations

from collections.abc import Mapping

import pytest

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.override import OverrideSession, encode_override, validate_override
from selfosc_mav.link.override_keeper import OverrideKeeper, RcReport
from selfosc_mav.link.params import float32, values_match
from tests.support.fake_link import FakeLink

pytestmark = pytest.mark.timeout(10)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_encode_override_ignore_and_release_values() -> None:
    fields = encode_override({4: 1600, 3: 0, 10: 1550, 12: 0})
    assert len(fields) == 18
    assert fields[3] == 1600 and fields[2] == 0  # ch3 released (0 on 1-8)
    assert fields[0] == 65535 and fields[7] == 65535  # 1-8 ignore
    assert fields[9] == 1550 and fields[11] == 65534  # 9-18 release = 65534
    assert fields[8] == 0 and fields[17] == 0  # 9-18 ignore


@pytest.mark.parametrize("bad", [{0: 1500}, {19: 1500}, {4: 500}, {4: 3000}])
def test_validate_override_rejects(bad: Mapping[int, int]) -> None:
    with pytest.raises(ConfigError):
        validate_override(bad)


def test_keeper_keepalive_only_after_quiet_period() -> None:
    sent: list[dict[int, int]] = []
    clock = Clock()
    k = OverrideKeeper(lambda ch: sent.append(dict(ch)), keepalive_s=0.5, clock=clock)
    assert not k.tick()  # nothing held
    k.send({4: 1600})
    clock.t += 0.4
    assert not k.tick()
    k.send({4: 1620})  # an answer resets the quiet period
    clock.t += 0.45
    assert not k.tick()
    clock.t += 0.1
    assert k.tick()
    assert sent == [{4: 1600}, {4: 1620}, {4: 1620}]
    assert k.keepalive_count == 1
    k.send({4: 0})  # release via 0 → nothing held, no keep-alive
    clock.t += 5
    assert not k.tick()
    assert k.held == {}


def test_keeper_release_without_monitor_is_unconfirmed_and_never_raises() -> None:
    sent: list[dict[int, int]] = []
    k = OverrideKeeper(lambda ch: sent.append(dict(ch)), clock=Clock(), sleep=lambda s: None)
    k.send({3: 1400, 4: 1700})
    assert k.release() is False  # nothing can confirm it: neutral once, then 0 three times
    assert sent[1:] == [{3: 1500, 4: 1500}] + [{3: 0, 4: 0}] * 3
    assert k.held == {}

    def dead(ch: Mapping[int, int]) -> None:
        raise OSError("link is gone")

    k2 = OverrideKeeper(dead, clock=Clock())
    k2._held = {4: 1700}
    k2.release()  # logs, does not raise
    assert k2.held == {}
    k2.close()


def test_session_over_fake_link_releases_and_answers_once() -> None:
    link = FakeLink()
    with OverrideSession(link, [4]) as s:
        sample = link.next_sample("yaw", 1.0)
        assert s.answer(sample, {4: 1600})
        assert not s.answer(sample, {4: 1700})
        with pytest.raises(ConfigError, match="not part of this session"):
            s.send({3: 1500})
    assert link.override_values(4) == [1600, 1500, 0]
    assert link.was_released([4])
    s.release()  # idempotent
    assert link.override_values(4) == [1600, 1500, 0]


def test_float32_comparison() -> None:
    assert values_match(0.1, float32(0.1))
    assert values_match(0.018, 0.018000001)  # within 2 ulp of float32
    assert not values_match(0.018, 0.0181)
    assert values_match(3, 3.0, 2)
    assert not values_match(3, 2.0, 2)
    assert not values_match(float("nan"), float("nan"))


# ---------------------------------------------------------------- confirmed release (fake monitor)
class FakeMonitor:
    """Scripted RC_CHANNELS reports: ``script[k]`` is what the k-th ``reports()`` call returns."""

    def __init__(self, clock: Clock, start: float | None, script: list[list[RcReport]], streaming: bool) -> None:
        self.clock, self.start, self.script, self.streaming = clock, start, script, streaming
        self.requests = 0
        self.calls = 0

    def __enter__(self) -> FakeMonitor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def start_vehicle_time_s(self) -> float | None:
        return self.start

    @property
    def reports_streaming(self) -> bool:
        return self.streaming

    def request_reports(self) -> None:
        self.requests += 1

    def reports(self, timeout_s: float) -> list[RcReport]:
        self.clock.t += max(timeout_s, 0.001)  # the wait passes in the injected clock
        self.calls += 1
        return self.script.pop(0) if self.script else []


def rep(t: float, pwm: int) -> RcReport:
    return RcReport(t, {4: pwm})


def keeper_with(mon: FakeMonitor, sent: list[dict[int, int]], clock: Clock, timeout_s: float = 2.0) -> OverrideKeeper:
    return OverrideKeeper(
        lambda ch: sent.append(dict(ch)),
        clock=clock,
        monitor=lambda chans: mon,
        release_timeout_s=timeout_s,
        resend_s=0.05,
        sleep=lambda s: None,
    )


def test_release_waits_for_two_fresh_neutral_reports_then_sends_zeros() -> None:
    clock = Clock()
    # stale neutral (t = 9.9 <= start 10.0), a duplicate, the relay value still applied, then neutral twice
    script = [[rep(9.9, 1500)], [rep(10.02, 1700)], [rep(10.04, 1500), rep(10.04, 1500)], [], [rep(10.06, 1500)]]
    mon = FakeMonitor(clock, 10.0, script, streaming=True)
    sent: list[dict[int, int]] = []
    k = keeper_with(mon, sent, clock)
    k.send({4: 1700})
    assert k.release([4]) is True
    assert k.last_release_confirmed is True
    assert mon.calls == 5 and mon.requests == 0
    values = [m[4] for m in sent]
    assert values[0] == 1700 and set(values[1:-3]) == {1500} and values[-3:] == [0, 0, 0]
    assert len(values[1:-3]) == 5  # neutral re-sent every resend_s until confirmed


def test_release_yields_to_a_pilot_value_but_not_to_an_older_value_of_ours() -> None:
    clock = Clock()
    # 1300 is an earlier relay value of ours (a reordered datagram may latch it): not released; then the pilot's
    # 1580, which we never sent, twice: somebody else has the channel, stop sending neutral over it
    script = [[rep(10.02, 1300)], [rep(10.04, 1580)], [rep(10.06, 1580)]]
    mon = FakeMonitor(clock, 10.0, script, streaming=True)
    sent: list[dict[int, int]] = []
    k = keeper_with(mon, sent, clock)
    k.send({4: 1300})
    k.send({4: 1700})
    assert k.release([4]) is True
    assert mon.calls == 3  # confirmed at the second pilot report, not at the deadline
    neutrals = [m[4] for m in sent[2:-3]]
    assert set(neutrals) == {1500} and len(neutrals) == 3


def test_release_unconfirmed_at_deadline_asks_for_rc_channels_and_logs(caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    mon = FakeMonitor(clock, 10.0, [], streaming=False)  # nothing ever arrives: a dead link
    sent: list[dict[int, int]] = []
    k = keeper_with(mon, sent, clock, timeout_s=1.0)
    t0 = clock.t
    assert k.release([4]) is False
    assert clock.t - t0 == pytest.approx(1.0, abs=0.06)  # bounded by release_timeout_s
    assert mon.requests == 2  # at once, then every 0.5 s while RC_CHANNELS is not streaming
    assert [m[4] for m in sent][-3:] == [0, 0, 0]
    assert "may still apply the last override" in caplog.text


def test_release_with_a_dead_sender_never_raises() -> None:
    clock = Clock()
    mon = FakeMonitor(clock, None, [[rep(1.0, 1500)], [rep(1.1, 1500)]], streaming=True)

    def dead(ch: Mapping[int, int]) -> None:
        raise OSError("link is gone")

    k = OverrideKeeper(dead, clock=clock, monitor=lambda chans: mon, release_timeout_s=1.0, sleep=lambda s: None)
    k._held = {4: 1700}
    assert k.release() is True  # the reports say neutral (start unknown: any report counts); sends failed
    assert k.held == {}


def test_session_exposes_release_outcome() -> None:
    link = FakeLink()
    with OverrideSession(link, [4]) as s:
        assert s.release_confirmed is None
        s.send({4: 1600})
    assert s.release_confirmed is True
    link.inject_release_unconfirmed()
    with OverrideSession(link, [4]) as s2:
        s2.send({4: 1600})
    assert s2.release_confirmed is False
    assert link.was_released([4]) and link.release_outcomes == [True, False]
