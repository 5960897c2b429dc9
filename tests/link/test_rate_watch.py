"""RateWatch: a stream slowed behind our back (a router's REQUEST_DATA_STREAM) is asked for again, or the run
stops with the cause named; and the relay experiment on a FakeLink behind a MAVProxy-like router."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from selfosc_mav.axes import Axis
from selfosc_mav.errors import ExperimentAbort
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.link.base import Sample
from selfosc_mav.link.rate_watch import RateWatch
from tests.support.fake_link import FakeLink
from tests.unit.test_relay_experiment import RATE_HZ, falcon_link, yaw_plan

#: MAVProxy's default --streamrate (traces README "Companion through MAVProxy as a router": every stream at 4 Hz).
ROUTER_HZ = 4.0


class Requests:
    """A link stand-in that records the rate requests."""

    def __init__(self) -> None:
        self.asked: list[tuple[str, float]] = []

    def request_rate(self, message: str, rate_hz: float) -> None:
        self.asked.append((message, rate_hz))


def feed(watch: RateWatch, times: list[float]) -> list[str]:
    return [watch.check(t) for t in times]


def test_a_steady_stream_is_left_alone() -> None:
    link = Requests()
    watch = RateWatch(link, "ATTITUDE", 100.0)
    assert set(feed(watch, [i / 100.0 for i in range(500)])) == {"ok"}
    assert link.asked == [] and watch.episodes == []
    assert watch.measured_hz == pytest.approx(100.0)


def test_random_loss_is_not_a_slow_stream() -> None:
    # 20 % of the datagrams lost at random, and once five in a row: the median spacing stays one interval
    rng = random.Random(1)
    link = Requests()
    watch = RateWatch(link, "ATTITUDE", 100.0)
    times = [i / 100.0 for i in range(1000) if rng.random() > 0.2 and not 500 <= i < 505]
    assert set(feed(watch, times)) == {"ok"}
    assert link.asked == []


def test_a_router_reset_is_asked_again_at_once_and_recovers() -> None:
    link = Requests()
    watch = RateWatch(link, "ATTITUDE", 100.0, also={"RC_CHANNELS": 100.0})
    fast = [i / 100.0 for i in range(200)]  # 0 .. 1.99 s
    slow = [2.0 + 0.25 * k for k in range(1, 3)]  # the router's 4 Hz: two samples
    back = [2.5 + i / 100.0 for i in range(1, 50)]
    statuses = feed(watch, fast + slow + back)
    assert statuses[200] == "low"
    # asked again at the first long spacing, the echo with it; once more only a second later (bounded)
    assert link.asked == [("ATTITUDE", 100.0), ("RC_CHANNELS", 100.0)]
    assert statuses[-1] == "ok"
    (episode,) = watch.episodes
    # it ends five spacings after the gap, when their median is fast again
    assert episode.start_s == pytest.approx(1.99) and episode.end_s == pytest.approx(2.54)
    assert episode.lowest_hz == pytest.approx(1.0 / 0.26)
    assert episode.rate_before_hz == pytest.approx(100.0)
    assert episode.requests == 1


def test_a_rate_that_stays_low_is_re_requested_every_second_then_lost() -> None:
    link = Requests()
    watch = RateWatch(link, "ATTITUDE", 100.0, grace_s=3.0)
    fast = [i / 100.0 for i in range(100)]
    slow = [0.99 + 0.25 * k for k in range(1, 20)]
    statuses = feed(watch, fast + slow)
    assert "lost" in statuses
    lost_at = slow[statuses.index("lost") - len(fast)]
    assert lost_at - 0.99 == pytest.approx(3.0, abs=0.25)
    assert len(link.asked) == 3  # at 1.24 s (the first long spacing), 2.24 s, 3.24 s; lost at 4.24 s
    text = watch.lost_message()
    assert "fell from 100 Hz to 4.0 Hz at t = 1.0 s" in text
    assert "MAVProxy: --streamrate -1" in text and "BlueOS" in text


def test_a_slow_down_without_a_gap_is_seen_by_the_median() -> None:
    # 100 Hz to 50 Hz: no spacing is long, but the median falls below 80 % of the asked rate
    link = Requests()
    watch = RateWatch(link, "ATTITUDE", 100.0)
    times = [i / 100.0 for i in range(100)] + [0.99 + k / 50.0 for k in range(1, 50)]
    statuses = feed(watch, times)
    assert "low" in statuses
    assert link.asked and link.asked[0] == ("ATTITUDE", 100.0)


def test_the_refresh_asks_again_periodically_when_enabled() -> None:
    link = Requests()
    watch = RateWatch(link, "ATTITUDE", 100.0, refresh_s=2.0)
    feed(watch, [i / 100.0 for i in range(1001)])
    assert len(link.asked) == 5  # at 0.01 s and every 2 s after


# ---------------------------------------------------------------- the experiment behind a router


class RoutedFakeLink(FakeLink):
    """A FakeLink with a MAVProxy-like router: every ``period_s`` of vehicle time it sets every stream to
    ``ROUTER_HZ`` (REQUEST_DATA_STREAM(ALL)); our SET_MESSAGE_INTERVAL puts it back (as the firmware does)."""

    def __init__(self, period_s: float, first_s: float, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.router_period_s = period_s
        self._next_reset_s = first_s
        self.resets = 0
        self.hold = False  # True: the router resets again right after every request (it wins)

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        if self.time_s >= self._next_reset_s:
            self._reset()
            self._next_reset_s += self.router_period_s
        return super().next_sample(axis, timeout_s)

    def request_rate(self, message: str, rate_hz: float) -> None:
        super().request_rate(message, rate_hz)
        if self.hold and self.resets:
            self._reset()

    def _reset(self) -> None:
        self.resets += 1
        for message in ("ATTITUDE", "GLOBAL_POSITION_INT", "RC_CHANNELS"):
            self._rates[message] = ROUTER_HZ


def routed(period_s: float, first_s: float) -> RoutedFakeLink:
    base = falcon_link()
    return RoutedFakeLink(
        period_s, first_s, yaw=base.plants[Axis.YAW], sample_rate_hz=RATE_HZ, armed=True
    )


def test_the_relay_holds_its_rate_behind_a_router(tmp_path: Path) -> None:
    link = routed(period_s=6.0, first_s=1.5)
    path = tmp_path / "yaw.record.json"
    result = RelayExperiment(link, yaw_plan(), path).run()
    assert result.record.outcome == "complete"
    assert link.resets >= 2
    episodes = result.record.rate_episodes
    assert len(episodes) == link.resets
    assert all(ep.end_s is not None and ep.longest_gap_s == pytest.approx(1.0 / ROUTER_HZ) for ep in episodes)
    assert any("came too slowly in the relay phase" in note for note in result.record.notes)
    # the re-requests put back the measurement stream and the echo alike
    assert ("RC_CHANNELS", RATE_HZ) in [r[:2] for r in link.rate_requests[-2:]]
    saved = RunRecord.load(path)
    assert saved.rate_episodes == episodes


def test_the_relay_stops_when_the_router_wins(tmp_path: Path) -> None:
    link = routed(period_s=100.0, first_s=1.5)
    link.hold = True
    path = tmp_path / "yaw.record.json"
    # t from the start of the settle phase (the watch's first sample)
    with pytest.raises(ExperimentAbort, match=r"fell from 200 Hz to 4\.0 Hz at t = 0\.5 s") as info:
        RelayExperiment(link, yaw_plan(), path).run()
    assert info.value.reason == "telemetry_rate"
    assert "--streamrate -1" in str(info.value)
    assert link.was_released([4])
    saved = RunRecord.load(path)
    assert saved.outcome == "aborted" and saved.abort_reason == "telemetry_rate"
    (episode,) = saved.rate_episodes
    assert episode.end_s is None and episode.requests >= 3


def test_old_records_without_episodes_still_load(tmp_path: Path) -> None:
    link = falcon_link()
    path = tmp_path / "yaw.record.json"
    RelayExperiment(link, yaw_plan(), path).run()
    import json

    raw = json.loads(path.read_text())
    assert raw.pop("rate_episodes") == []
    path.write_text(json.dumps(raw))
    assert RunRecord.load(path).rate_episodes == []
    assert math.isfinite(RunRecord.load(path).setpoint)


def test_episodes_reach_the_journal_of_a_killed_run(tmp_path: Path) -> None:
    # the journal is all a SIGKILLed run leaves: its episodes must be in it as plain JSON, and load back
    from selfosc_mav.experiment.record import Recorder, journal_path
    from selfosc_mav.link.rate_watch import RateEpisode

    record = RunRecord(axis="yaw", vehicle_system_id=1, hysteresis=0.1, relay_amplitude=0.5, setpoint=0.0,
                       started_utc="2026-12-16T00:00:00+00:00")
    path = tmp_path / "yaw.record.json"
    rec = Recorder(record, path)
    rec.sample(1.0, 0.0, 0.0, 0.0, 0.0)
    record.rate_episodes = [RateEpisode(message="ATTITUDE", start_s=1.0, end_s=1.5, rate_before_hz=100.0,
                                        lowest_hz=4.0, longest_gap_s=0.25, requests=1, phase="relay")]
    rec.journal("rate_episodes")  # a metadata line is flushed at once
    loaded = RunRecord.load(journal_path(path))
    assert loaded.rate_episodes == record.rate_episodes
