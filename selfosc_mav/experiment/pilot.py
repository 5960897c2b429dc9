"""Pilot input on the tuned channel, seen in the override echo (RC_CHANNELS).

ArduSub applies the latest RC override per channel from any GCS with the GCS system id, and turns a
joystick's MANUAL_CONTROL into overrides too (ardusub-mavlink.md §3.2–3.3). A pilot who moves the tuned
channel during the relay therefore fights it at the telemetry rate, and the oscillation identified would be
corrupted. ArduPilot's and PX4's autotune abort on pilot stick input; so does the experiment: the PWM the
vehicle reports applying on our channel must be one that we sent, allowing for the command path's delay.

Matching rule
-------------
Our commands form *segments*: runs of one PWM value, from the vehicle time of the first sample it answered
(``t_start``) to that of the last (``t_end``). An echo at vehicle time τ showing PWM v is ours when some
segment S of value v began before τ and either

* S ended less than the window W before τ (a late datagram, a reordered one, a lost run of newer ones:
  whatever left S in force has to have been sent within the command path's delay), or
* no newer segment has yet shown in an echo stamped before τ and S ended less than ``max_stale_s`` before
  τ (the vehicle has not received our newer value yet: a command path slower than W, before its delay is
  known), or
* S is our newest segment: it is what we command now (the link's keep-alive holds it), however long ago we
  last answered a sample with it. Vehicle time runs on while the companion is busy (a simulator paced by
  ``--speedup`` until our override is active, a slow host): a gap of seconds between two of our samples,
  seen in the first echo after it, is no one else's input (FALCON yaw under a drifting current: 3.6 s of
  vehicle time between the settle phase's first two samples after a long analysis, taken for a pilot).

W is the larger of ``window_s`` and 1.5 × the longest delay measured so far from switch to echo (plus two
echo intervals), capped at ``max_stale_s``. Before our first command the vehicle may show anything (what it
had before the experiment): a wildcard segment stands for that, until one of our values shows. A pilot's
value is one we never sent, or one we sent longer ago than that: ``mismatches`` such echoes with distinct
stamps within ``within_s`` of vehicle time are pilot input. Duplicated echoes (same stamp) count once;
late ones are judged by their own stamp, so neither raises a false alarm.

Pure logic: no link, no clock, no logging.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from selfosc_mav.link.base import ChannelEcho

#: A report within this many µs of a commanded PWM shows that command (the vehicle's rounding).
PWM_MATCH_US = 1


@dataclass
class _Segment:
    value: int | None  # None: what the vehicle had before our first command (matches anything)
    t_start: float
    t_end: float
    confirmed_s: float | None = None  # vehicle time of the earliest echo that showed it


@dataclass(frozen=True)
class PilotInput:
    """Evidence of someone else commanding the tuned channel."""

    channel: int
    time_s: float
    """Vehicle time of the echo that decided it [s]."""
    pwm_us: int
    """What the vehicle applied [µs]."""
    sent_us: tuple[int, ...]
    """The PWM values we sent in the window before it [µs]."""
    window_s: float
    """The window that was allowed for the command path [s of vehicle time]."""
    first_time_s: float
    """Vehicle time of the first mismatching echo counted [s]."""

    def describe(self) -> str:
        sent = ", ".join(f"{v} µs" for v in self.sent_us) or "nothing"
        return (
            f"pilot input on RC{self.channel}: the vehicle applied {self.pwm_us} µs at t={self.time_s:.3f} s "
            f"(first seen at t={self.first_time_s:.3f} s), while we sent {sent} in the {self.window_s:.2f} s "
            "before; yielding to the pilot"
        )


class PilotWatch:
    """Judge RC_CHANNELS reports of one channel against the overrides we sent (module docstring).

    Parameters
    ----------
    channel : int
        The tuned RC channel (1..18).
    window_s : float
        Least command-path allowance W [s of vehicle time].
    mismatches : int
        Echoes with distinct stamps not explained by our commands that make pilot input.
    within_s : float
        ... if they fall within this span of vehicle time [s].
    max_stale_s : float
        Longest any value of ours may stay in force after we stopped sending it [s of vehicle time].
    """

    def __init__(
        self, channel: int, window_s: float = 0.5, mismatches: int = 1, within_s: float = 0.5, max_stale_s: float = 3.0
    ) -> None:
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
        if mismatches < 1:
            raise ValueError(f"mismatches must be >= 1, got {mismatches!r}")
        self.channel = channel
        self.window_s = window_s
        self.mismatches = mismatches
        self.within_s = within_s
        self.max_stale_s = max(max_stale_s, window_s)
        self._segments: list[_Segment] = []
        self._bad: set[float] = set()
        self.max_delay_s = 0.0
        """Longest switch-to-echo delay seen so far [s of vehicle time]."""
        self.echo_interval_s = 0.0
        """Smallest positive spacing of echo stamps seen (about the report interval) [s]."""
        self.last_echo_s: float | None = None
        """Newest echo stamp seen [s of vehicle time]."""
        self.echoes_seen = 0
        self.mismatches_seen = 0

    # -- input -------------------------------------------------------------------------------------------
    def sent(self, time_s: float, pwm_us: int) -> None:
        """We answered the sample stamped ``time_s`` with ``pwm_us`` (vehicle time, non-decreasing)."""
        if not self._segments:
            self._segments.append(_Segment(None, -math.inf, time_s))
        last = self._segments[-1]
        if last.value == int(pwm_us) and time_s >= last.t_end:
            last.t_end = time_s
            return
        self._segments.append(_Segment(int(pwm_us), time_s, time_s))

    @property
    def window_now_s(self) -> float:
        """The command-path window W in use [s of vehicle time]."""
        measured = 1.5 * self.max_delay_s + 2.0 * self.echo_interval_s
        return min(max(self.window_s, measured), self.max_stale_s)

    def check(self, echoes: Iterable[ChannelEcho]) -> PilotInput | None:
        """Judge new echoes (any order, duplicates allowed); the evidence once pilot input is certain."""
        found: PilotInput | None = None
        for echo in sorted(echoes, key=lambda e: e.time_s):
            verdict = self._judge(echo)
            if verdict is not None and found is None:
                found = verdict
        return found

    # -- internals ---------------------------------------------------------------------------------------
    def _judge(self, echo: ChannelEcho) -> PilotInput | None:
        tau, value = echo.time_s, int(echo.pwm_us)
        if not math.isfinite(tau) or not self._segments:
            return None  # nothing sent yet: nothing to judge against
        self.echoes_seen += 1
        if self.last_echo_s is not None:
            gap = abs(tau - self.last_echo_s)
            if gap > 0.0 and (self.echo_interval_s == 0.0 or gap < self.echo_interval_s):
                self.echo_interval_s = gap
        if self.last_echo_s is None or tau > self.last_echo_s:
            self.last_echo_s = tau
        window = self.window_now_s
        newer_confirmed = math.inf  # earliest confirmation of a segment newer than the one looked at
        for seg in reversed(self._segments):
            if seg.t_start < tau and (seg.value is None or abs(seg.value - value) <= PWM_MATCH_US):
                age = tau - seg.t_end
                # what the vehicle had before us ends for good once one of our values showed
                recent = age <= window and seg.value is not None
                newest = seg is self._segments[-1] and seg.value is not None
                if recent or newest or (newer_confirmed >= tau and age <= self.max_stale_s):
                    self._confirm(seg, tau)
                    return None
            if seg.confirmed_s is not None:
                newer_confirmed = min(newer_confirmed, seg.confirmed_s)
            if tau - seg.t_end > self.max_stale_s:
                break  # older segments ended even longer ago
        return self._mismatch(tau, value, window)

    def _confirm(self, seg: _Segment, tau: float) -> None:
        if seg.value is None:
            return
        if seg.confirmed_s is None:
            # the first report of a new value bounds the command path's delay from above
            if seg is not self._segments[1]:
                self.max_delay_s = max(self.max_delay_s, tau - seg.t_start)
            seg.confirmed_s = tau
        elif tau < seg.confirmed_s:
            seg.confirmed_s = tau

    def _mismatch(self, tau: float, value: int, window: float) -> PilotInput | None:
        self.mismatches_seen += 1
        self._bad.add(tau)  # a duplicated echo has the same stamp and counts once
        newest = max(self._bad)
        self._bad = {t for t in self._bad if newest - t <= self.within_s}
        recent = [t for t in self._bad if abs(tau - t) <= self.within_s]
        if len(recent) < self.mismatches:
            return None
        sent = sorted(
            {s.value for s in self._segments if s.value is not None and tau - s.t_end <= window and s.t_start < tau}
        )
        return PilotInput(self.channel, tau, value, tuple(sent), window, min(recent))
