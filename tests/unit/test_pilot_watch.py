"""Yielding to the pilot (issue 10 item 1): the override echo judged against what we sent.

The FakeLink applies a pilot's override as ArduSub does (the latest per channel wins) and reports RC_CHANNELS
with every sample; :class:`LossyLink` adds a command path with delay, jitter, loss, duplication and
reordering (150 ms ± 30 ms each way, 20 % loss: the issue's campaign numbers).
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from pathlib import Path

import pytest

from selfosc_mav.errors import CommandRejectedError, ExperimentAbort
from selfosc_mav.experiment.pilot import PilotWatch
from selfosc_mav.experiment.plan import ExperimentPlan
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import Axis, ChannelEcho, Sample
from selfosc_mav.link.override import validate_override
from tests.support.fake_link import FakeLink, FakePlant, OverrideRecord

# FALCON yaw, paper Table 1 (I_r 80, k_r 300), through a 600 N·m full-scale yaw command.
FALCON_YAW = {"alpha": 80.0, "k_lin": 300.0, "full_scale": 600.0}
RATE_HZ = 200.0  # the FALCON profile's telemetry rate (params/vehicles/falcon.toml)
RELAY_PWM = (1300, 1700)  # C = 0.5 of full stick


def yaw_plan(**overrides: object) -> ExperimentPlan:
    base: dict[str, object] = {
        "axis": "yaw", "channel": 4,
        # Paper Table 2 experiment 1: x_a = 10°, C = 300 N·m = 0.5 of 600 N·m.
        "relay": RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5),
        "settle_s": 1.0, "max_duration_s": 20.0, "telemetry_rate_hz": RATE_HZ,
    }
    base.update(overrides)
    return ExperimentPlan(**base)  # type: ignore[arg-type]


class LossyLink(FakeLink):
    """FakeLink behind a lossy network: our overrides act ``rtt_s`` ± ``jitter_s`` after the sample they answer
    (the sample's trip down plus the override's trip up), echoes reach us up to ``2·jitter_s`` late (their trip
    down, relative to the samples'), each datagram is lost with ``loss`` and duplicated with ``duplicate``."""

    def __init__(self, *, rtt_s: float, jitter_s: float, loss: float, duplicate: float, seed: int,
                 **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self._net = random.Random(seed)
        self.rtt_s, self.jitter_s, self.loss, self.duplicate = rtt_s, jitter_s, loss, duplicate
        self._up: list[tuple[float, dict[int, int]]] = []
        self._down: list[tuple[float, ChannelEcho]] = []
        self._watched: dict[int, None] = {}

    def _copies(self) -> int:
        if self._net.random() < self.loss:
            return 0
        return 2 if self._net.random() < self.duplicate else 1

    def send_override(self, channels: Mapping[int, int]) -> None:
        values = validate_override(channels)
        self.overrides.append(OverrideRecord(self.time_s, dict(values), True))
        for _ in range(self._copies()):
            due = self.time_s + self.rtt_s + self._net.uniform(-self.jitter_s, self.jitter_s)
            self._up.append((due, values))

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        step = 1.0 / self._rate("ATTITUDE" if axis == "yaw" else "GLOBAL_POSITION_INT")
        self._up.sort(key=lambda u: u[0])
        while self._up and self._up[0][0] <= self.time_s + step:  # arrival order: the latest arrival wins
            _, values = self._up.pop(0)
            for ch, pwm in values.items():
                if pwm == 0:
                    self._rc.pop(ch, None)
                else:
                    self._rc[ch] = pwm
        sample = super().next_sample(axis, timeout_s)
        for ch in self._watched:
            for echo in super().channel_echoes(ch):
                for _ in range(self._copies()):
                    self._down.append((echo.time_s + self._net.uniform(0.0, 2.0 * self.jitter_s), echo))
        return sample

    def channel_echoes(self, channel: int) -> list[ChannelEcho]:
        if channel not in self._watched:
            self._watched[channel] = None
            super().channel_echoes(channel)
        arrived = [e for t, e in self._down if t <= self.time_s]
        self._down = [(t, e) for t, e in self._down if t > self.time_s]
        self._net.shuffle(arrived)  # arrival order is not stamp order
        return arrived

    def release_override(self, channels: object) -> bool:  # type: ignore[override]
        chans = sorted({int(c) for c in channels})  # type: ignore[attr-defined]
        for value in (1500, 0):  # sent twice: a lossy release is tests/link/test_release_udp.py's topic
            for _ in range(2):
                self.send_override({c: value for c in chans})
        self._rc.clear()
        return True


def lossy_falcon(seed: int, rtt_s: float = 0.3, **kwargs: object) -> LossyLink:
    # 150 ms ± 30 ms each way, 20 % loss, 10 % duplication: issue 10's campaign conditions
    return LossyLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True, rtt_s=rtt_s,  # type: ignore[arg-type]
                     jitter_s=0.03, loss=0.2, duplicate=0.1, seed=seed, **kwargs)


def falcon_link() -> FakeLink:
    return FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True)  # type: ignore[arg-type]


# -- the watch on synthetic sequences ------------------------------------------------------------------------


def sent_run(watch: PilotWatch, t0: float, t1: float, pwm: int, dt: float = 0.005) -> float:
    t = t0
    while t < t1 - 1e-9:
        watch.sent(t, pwm)
        t += dt
    return t


def test_stale_value_after_a_switch_is_ours_even_with_a_slow_command_path() -> None:
    # 1500 for 2 s, then 1700: the vehicle still applies 1500 for 1.8 s (a 1.8 s command path, beyond the
    # 0.5 s window); until 1700 shows, 1500 stays ours. Then 1700 shows; a late 1500 stamped before that is
    # still ours (its own stamp is judged), a 1500 after it and beyond the measured delay is not.
    watch = PilotWatch(4, window_s=0.5, mismatches=1)
    sent_run(watch, 0.0, 2.0, 1500)
    sent_run(watch, 2.0, 6.0, 1700)
    assert watch.check([ChannelEcho(2.0 + 0.005 * k, 1500) for k in range(360)]) is None  # up to 3.8 s
    assert watch.check([ChannelEcho(3.81, 1700)]) is None
    assert watch.max_delay_s == pytest.approx(1.81)
    assert watch.check([ChannelEcho(3.5, 1500)]) is None  # a reordered, late report from before the switch
    found = watch.check([ChannelEcho(5.9, 1500)])  # 3.9 s after we last sent 1500: beyond max_stale_s (3 s)
    assert found is not None and found.pwm_us == 1500 and found.sent_us == (1700,)


def test_pilot_neutral_stick_during_the_relay_is_seen() -> None:
    # A joystick at rest sends yaw 1500 (MANUAL_CONTROL r = 0): once our 1700 showed, a 1500 more than the
    # window after we last sent it is the pilot's, although we sent 1500 ourselves while settling.
    watch = PilotWatch(4, window_s=0.5, mismatches=2)
    sent_run(watch, 0.0, 2.0, 1500)
    sent_run(watch, 2.0, 4.0, 1700)
    assert watch.check([ChannelEcho(2.0 + 0.005 * k, 1500) for k in range(1, 5)] + [ChannelEcho(2.03, 1700)]) is None
    assert watch.check([ChannelEcho(2.6, 1500)]) is None  # one report: not yet certain
    assert watch.check([ChannelEcho(2.6, 1500)]) is None  # its duplicate (same stamp) counts once
    found = watch.check([ChannelEcho(2.64, 1500)])
    assert found is not None and found.first_time_s == 2.6 and found.time_s == 2.64
    assert "pilot input on RC4: the vehicle applied 1500 µs at t=2.640 s" in found.describe()
    assert "while we sent 1700 µs" in found.describe()


def test_a_value_we_never_sent_is_the_pilot_at_once() -> None:
    watch = PilotWatch(4, window_s=0.5, mismatches=2)
    sent_run(watch, 0.0, 1.0, 1500)
    sent_run(watch, 1.0, 1.5, 1300)
    assert watch.check([ChannelEcho(1.01, 1300), ChannelEcho(1.2, 1580)]) is None
    found = watch.check([ChannelEcho(1.24, 1580)])
    assert found is not None and found.pwm_us == 1580 and set(found.sent_us) == {1300, 1500}
    # two mismatches further apart than within_s (0.5 s) are not counted together
    watch = PilotWatch(4, window_s=0.5, mismatches=2, within_s=0.5)
    sent_run(watch, 0.0, 3.0, 1500)
    assert watch.check([ChannelEcho(0.5, 1580)]) is None
    assert watch.check([ChannelEcho(1.1, 1580)]) is None


def test_what_the_vehicle_had_before_us_is_not_a_pilot() -> None:
    # Before our first command shows, the vehicle reports whatever it had (0 without an RC receiver).
    watch = PilotWatch(4, window_s=0.5, mismatches=1)
    sent_run(watch, 10.0, 12.0, 1500)
    assert watch.check([ChannelEcho(10.0 + 0.01 * k, 0) for k in range(1, 40)]) is None
    assert watch.check([ChannelEcho(10.4, 1500)]) is None
    assert watch.check([ChannelEcho(11.5, 0)]) is not None


@pytest.mark.parametrize("value", [math.inf, -1.0, 0.0])
def test_bad_window_is_refused(value: float) -> None:
    with pytest.raises(ValueError, match="window_s"):
        PilotWatch(4, window_s=value)


# -- the experiment ---------------------------------------------------------------------------------------


def test_pilot_mid_relay_aborts_within_half_a_second_and_releases(tmp_path: Path) -> None:
    link = falcon_link()
    # A second GCS's joystick: yaw 1580 µs at 25 Hz (QGroundControl's MANUAL_CONTROL rate) from t = 4 s,
    # mid-relay (the relay starts after the 1 s settle).
    link.inject_pilot(4, 1580, at_time_s=4.0, every_s=0.04, until_s=30.0)
    path = tmp_path / "yaw.record.json"
    with pytest.raises(ExperimentAbort) as info:
        RelayExperiment(link, yaw_plan(), path).run()
    assert info.value.reason == "pilot"
    assert "pilot input on RC4: the vehicle applied 1580 µs" in str(info.value)
    assert link.was_released([4])
    record = RunRecord.load(path)
    assert (record.outcome, record.abort_reason, record.pilot_watch) == ("aborted", "pilot", True)
    # issue 10 target: aborted within 0.5 s of vehicle time of the first pilot message; here that message
    # decides, seen in the next report (one 5 ms sample later); that sample got no relay command
    assert 4.0 - 1e-9 < link.time_s <= 4.0 + 1.0 / RATE_HZ + 1e-9
    assert record.time_s[-1] < link.time_s
    # no relay command went out after the abort: the last ones sent are the release
    assert link.override_values(4)[-2:] == [1500, 0]
    assert not (tmp_path / "yaw.record.jsonl").exists()  # the final record replaced the journal


def test_pilot_while_settling_aborts_before_the_relay(tmp_path: Path) -> None:
    link = falcon_link()
    # the pilot's joystick (50 Hz) is active before the experiment starts (its rate check ends at t = 1 s)
    link.inject_pilot(4, 1650, at_time_s=0.5, every_s=0.02, until_s=5.0)
    with pytest.raises(ExperimentAbort, match="pilot input on RC4") as info:
        RelayExperiment(link, yaw_plan(), tmp_path / "s.record.json").run()
    assert info.value.reason == "pilot"
    record = RunRecord.load(tmp_path / "s.record.json")
    # decided by the first pilot report after our first command showed: one pilot message, one sample
    assert record.relay_start_index == 0 and link.time_s - record.time_s[0] <= 0.02 + 1.0 / RATE_HZ + 1e-9
    assert all(v in (1500, 0) for v in link.override_values(4))  # the relay never started


def test_pilot_mode_is_left_alone_after_a_pilot_abort() -> None:
    link = FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True, mode=2)  # type: ignore[arg-type]
    link.inject_pilot(4, 1580, at_time_s=3.0, every_s=0.04, until_s=30.0)
    with pytest.raises(ExperimentAbort):
        RelayExperiment(link, yaw_plan()).run()
    assert link.mode == 19  # MANUAL kept: the pilot is flying it; ALT_HOLD would take the stick away


@pytest.mark.parametrize("seed", range(4))
def test_no_false_pilot_over_a_whole_lossy_run(seed: int) -> None:
    # 150 ms ± 30 ms each way, 20 % loss, 10 % duplication, reordered echoes: stale, late and duplicated
    # reports of our own values are never taken for a pilot, over the whole settle and relay.
    # One unexplained report aborts (pilot_mismatches = 1, the default): none occurs.
    link = lossy_falcon(seed)
    result = RelayExperiment(link, yaw_plan(max_duration_s=25.0, evidence_min_cycles=None)).run()
    assert result.record.outcome == "complete"
    assert len(result.record.echo_time_s) > 1000
    assert result.stop_reason in ("steady", "time_limit")


@pytest.mark.parametrize("seed", range(3))
def test_pilot_is_seen_through_a_lossy_link(seed: int) -> None:
    link = lossy_falcon(seed)
    link.inject_pilot(4, 1580, at_time_s=6.0, every_s=0.04, until_s=60.0)
    with pytest.raises(ExperimentAbort) as info:
        RelayExperiment(link, yaw_plan(max_duration_s=25.0, evidence_min_cycles=None)).run()
    assert info.value.reason == "pilot"
    # issue 10 target, vehicle time: 0.5 s from the first pilot message, here with reports up to 60 ms late
    assert 6.0 < link.time_s <= 6.5


def test_slow_command_path_is_learned_not_taken_for_a_pilot() -> None:
    # A 1.2 s command path (beyond the 0.5 s window; the simulator's --command-latency-s goes to 2 s): the
    # first switch is judged by "not yet shown", later ones by the measured delay.
    link = lossy_falcon(7, rtt_s=1.2)
    result = RelayExperiment(link, yaw_plan(max_duration_s=60.0, evidence_min_cycles=None)).run()
    assert result.record.outcome == "complete"
    assert result.record.relay_duration_s() > 20.0  # many switches judged


class RefusingLink(FakeLink):
    """A vehicle that refuses RC_CHANNELS (SET_MESSAGE_INTERVAL denied, no data stream to fall back to)."""

    def request_rate(self, message: str, rate_hz: float) -> None:
        if message == "RC_CHANNELS":
            raise CommandRejectedError("SET_MESSAGE_INTERVAL for RC_CHANNELS at 200 Hz MAV_RESULT_DENIED")
        super().request_rate(message, rate_hz)


def test_refused_echo_stops_before_any_override(tmp_path: Path) -> None:
    link = RefusingLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True)  # type: ignore[arg-type]
    with pytest.raises(ExperimentAbort, match=r"the vehicle refused RC_CHANNELS .*cannot see pilot input on RC4"
                       ) as info:
        RelayExperiment(link, yaw_plan(), tmp_path / "r.record.json").run()
    assert info.value.reason == "no_echo"
    assert link.overrides == []  # refused in the precheck: the override was never taken
    assert RunRecord.load(tmp_path / "r.record.json").abort_reason == "no_echo"


def test_refused_echo_allowed_to_run_blind_is_noted(tmp_path: Path) -> None:
    link = RefusingLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True)  # type: ignore[arg-type]
    result = RelayExperiment(link, yaw_plan(require_pilot_watch=False), tmp_path / "r.record.json").run()
    record = RunRecord.load(tmp_path / "r.record.json")
    assert result.record.outcome == record.outcome == "complete"
    assert record.pilot_watch is False and record.echo_channel is None
    assert "pilot input on RC4 is NOT watched: the vehicle refused RC_CHANNELS" in record.notes[0]


def test_our_newest_value_is_ours_however_long_since_we_last_answered_a_sample() -> None:
    # FALCON yaw under a drifting current (benchmarks/drift.py, seed 1, before this fix): after a long analysis
    # the settle phase answered the sample at 4575.825 s with 1500 and the next one only 3.6 s of vehicle time
    # later (the simulator free-runs at --speedup until our override is active); the echo at 4579.430 s showing
    # our 1500 was taken for a pilot. Our newest value is what we command now: no staleness bound on it ...
    watch = PilotWatch(4, window_s=0.5, mismatches=1)
    watch.sent(4575.825, 1500)
    assert watch.check([ChannelEcho(4579.430, 1500)]) is None
    # ... while a value we never sent is still the pilot's, and so is an older value once a newer one showed
    assert watch.check([ChannelEcho(4579.435, 1620)]) is not None
    watch2 = PilotWatch(4, window_s=0.5, mismatches=1)
    watch2.sent(10.0, 1500)
    watch2.sent(10.005, 1700)
    assert watch2.check([ChannelEcho(10.05, 1700)]) is None
    found = watch2.check([ChannelEcho(20.0, 1500)])
    assert found is not None and found.sent_us == ()
