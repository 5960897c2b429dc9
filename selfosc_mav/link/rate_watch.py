"""Watching a telemetry stream's rate for a whole run, on vehicle timestamps, and asking for it again.

A ground station or a router on the same vehicle may reset the stream rates at any time: MAVProxy with its
default ``--streamrate 4`` sends REQUEST_DATA_STREAM(MAV_DATA_STREAM_ALL, 4 Hz) as system 255 at connect and
every 15 s, which the firmware applies to every message of every group (GCS_MAVLINK::handle_request_data_stream
→ initialise_message_intervals_for_stream), undoing our SET_MESSAGE_INTERVAL (ATTITUDE, GLOBAL_POSITION_INT and
RC_CHANNELS back to 4 Hz; /work/shared/ardusub-sitl-traces README "Companion through MAVProxy as a router").
QGroundControl, Mission Planner and BlueOS do the same kind of thing.

:class:`RateWatch` is fed the vehicle time of every sample the run receives (:meth:`RateWatch.check`). An
*episode* starts when one spacing is longer than ``gap_s`` (default 10 asked intervals, at least 0.1 s: even at
20 % random loss ten datagrams in a row go missing with probability 1e-7, so a gap means the vehicle slowed
down) or when the median spacing over the last ``window_s`` falls below ``min_fraction`` of the asked rate.
The rate is asked for again at once (MAV_CMD_SET_MESSAGE_INTERVAL, through ``link.request_rate``) and then every
``rerequest_s`` while the episode lasts; it ends when the median of the last :data:`RECOVERY_SPACINGS` spacings
is back above the floor. An episode open longer than ``grace_s`` makes the status ``"lost"``: the caller
aborts (:meth:`RateWatch.lost_message` says why and what to do).

Requests are synchronous (the link waits for the COMMAND_ACK): they happen only while the stream is already
slow, when an RTT is small beside the spacing. All times are vehicle seconds, so a run against a simulator
or a FakeLink behaves the same however fast the host is.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping, Sequence
from itertools import pairwise
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict

from selfosc_mav.errors import CommandRejectedError, ConfigError, LinkError

__all__ = ["RECOVERY_SPACINGS", "ROUTER_HINT", "RateEpisode", "RateStatus", "RateWatch"]

log = logging.getLogger(__name__)

RateStatus = Literal["ok", "low", "lost"]

#: Spacings (after an episode began) whose median must be back above the floor to end it.
RECOVERY_SPACINGS = 5

#: What sets stream rates behind the companion's back, and how to make it stop (the abort message ends so).
ROUTER_HINT = (
    "another ground station or a router (MAVProxy --streamrate, BlueOS, QGroundControl, Mission Planner) is "
    "setting the stream rates; set it to leave them alone (MAVProxy: --streamrate -1; QGroundControl: "
    "Application Settings > MAVLink > Stream Rates > Controlled by vehicle; Mission Planner: Telemetry Rates "
    "-1), or connect the companion where no other station resets them, or lower telemetry_rate_hz in the "
    "vehicle profile"
)


class RateRequester(Protocol):
    """What the watch needs of a link (the TelemetrySource role's request)."""

    def request_rate(self, message: str, rate_hz: float) -> None: ...


class RateEpisode(BaseModel):
    """One stretch of a run where ``message`` arrived too slowly, in vehicle seconds."""

    model_config = ConfigDict(extra="forbid")

    message: str
    start_s: float
    """Vehicle time of the last sample before the stream slowed (the start of the first long spacing)."""
    end_s: float | None = None
    """Vehicle time the rate was back above the floor; None: it never came back (the run stopped)."""
    rate_before_hz: float
    """Median rate over the window before the episode [Hz]."""
    lowest_hz: float
    """One over the longest spacing in the episode [Hz]."""
    longest_gap_s: float
    """The longest spacing between two samples in the episode [s]."""
    requests: int = 0
    """How many times the rate was asked for again in the episode."""
    phase: str = ""
    """What the run was doing when it began (e.g. ``"settle"``, ``"relay"``)."""


def longest_clear_stretch(episodes: Sequence[RateEpisode], t_start: float, t_end: float
                          ) -> tuple[float, float] | None:
    """The longest stretch of [``t_start``, ``t_end``] clear of the episodes (an open one, ``end_s`` None,
    runs to the end), as (begin, end) in vehicle seconds; None when episodes cover it all. No episode in it:
    the whole span."""
    gaps = sorted((ep.start_s, ep.end_s if ep.end_s is not None else math.inf) for ep in episodes
                  if (ep.end_s is None or ep.end_s > t_start) and ep.start_s < t_end)
    stretches, begin = [], t_start
    for start, end in gaps:
        if start > begin:
            stretches.append((begin, start))
        begin = max(begin, end)
    if begin < t_end:
        stretches.append((begin, t_end))
    return max(stretches, key=lambda s: s[1] - s[0]) if stretches else None


def _median(values: Sequence[float]) -> float:
    """np.median of a few finite floats, number for number (the middle one, or the mean (a + b) / 2 of the two
    middle ones), in plain Python: :meth:`RateWatch.check` asks for the window's median twice per sample, and
    numpy's took 45 µs of dispatch for some 50 spacings (a fifth of a FakeLink depth tune's CPU, profiled)."""
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else (ordered[mid - 1] + ordered[mid]) / 2.0


class RateWatch:
    """The sliding-window rate of one message during a run, re-requested when it falls (module docstring).

    Parameters
    ----------
    link : RateRequester
        Where the rate is asked for again (``request_rate(message, hz)``).
    message : str
        The watched message (e.g. ``"ATTITUDE"``).
    asked_hz : float
        The rate asked for [Hz].
    min_fraction : float
        Floor, as a fraction of ``asked_hz`` (the profile's ``min_rate_fraction``).
    grace_s : float
        How long an episode may last before the status is ``"lost"`` [s of vehicle time].
    rerequest_s : float
        Least spacing of re-requests while an episode lasts [s of vehicle time].
    window_s : float
        Length of the window whose median spacing gives the rate [s of vehicle time].
    gap_s : float, optional
        A spacing longer than this starts an episode at once [s]; default ``max(10 / asked_hz, 0.1)``.
    also : mapping, optional
        Other messages to ask for again with it, and their rates [Hz] (e.g. the RC_CHANNELS echo: a router
        resets every stream at once).
    refresh_s : float, optional
        Ask for every rate again this often even when all is well [s of vehicle time]; None: only when slow.
        A router's reset comes after our request whatever we do, so this only helps against a request that
        was lost, at one blocking request per stream and period.
    """

    def __init__(
        self,
        link: RateRequester,
        message: str,
        asked_hz: float,
        *,
        min_fraction: float = 0.8,
        grace_s: float = 3.0,
        rerequest_s: float = 1.0,
        window_s: float = 0.5,
        gap_s: float | None = None,
        also: Mapping[str, float] | None = None,
        refresh_s: float | None = None,
    ) -> None:
        if not (math.isfinite(asked_hz) and asked_hz > 0):
            raise ConfigError(f"RateWatch {message}: asked rate must be > 0 Hz, got {asked_hz!r}")
        if not 0 < min_fraction <= 1:
            raise ConfigError(f"RateWatch {message}: min_fraction must be in (0, 1], got {min_fraction!r}")
        self._link = link
        self.message = message.upper()
        self.asked_hz = float(asked_hz)
        self.floor_hz = min_fraction * self.asked_hz
        self.grace_s = grace_s
        self._rerequest_s = rerequest_s
        self._window_s = window_s
        self.gap_s = gap_s if gap_s is not None else max(10.0 / self.asked_hz, 0.1)
        self._also = dict(also or {})
        self._refresh_s = refresh_s
        self._times: deque[float] = deque()
        self._first_s: float | None = None
        self._last_request_s = -math.inf
        self._open: RateEpisode | None = None
        self._since_open: list[float] = []
        self.episodes: list[RateEpisode] = []
        self.status: RateStatus = "ok"
        self.requests = 0
        self.request_errors: list[str] = []
        self.phase = ""

    # ------------------------------------------------------------------ reading
    @property
    def measured_hz(self) -> float:
        """One over the median spacing in the window [Hz] (nan before two samples)."""
        times = self._times
        if len(times) < 2:
            return math.nan
        spacing = _median([b - a for a, b in pairwise(times)])
        return 1.0 / spacing if spacing > 0 else math.nan

    # ------------------------------------------------------------------ feeding
    def check(self, sample_time_s: float) -> RateStatus:
        """Take the vehicle time [s] of the next sample; re-request if slow; return (and keep) the status."""
        t = float(sample_time_s)
        if self._first_s is None:
            self._first_s = t
        previous = self._times[-1] if self._times else None
        if previous is not None and t <= previous:
            return self.status  # not newer (the sample guard judges a vehicle time going back)
        before_hz = self.measured_hz
        self._times.append(t)
        while len(self._times) > RECOVERY_SPACINGS + 1 and self._times[0] < t - self._window_s:
            self._times.popleft()
        if previous is None:
            return self.status
        spacing = t - previous
        if self._open is None:
            slow = self.measured_hz < self.floor_hz and len(self._times) > RECOVERY_SPACINGS
            if spacing > self.gap_s:
                self._begin(previous, before_hz, spacing, t)
            elif slow:
                self._begin(t, before_hz, float(np.max(np.diff(np.asarray(self._times)))), t)
            elif self._refresh_s is not None and t - self._last_request_s >= self._refresh_s:
                self._request(t)
            return self.status
        return self._follow(t, spacing)

    def _begin(self, start_s: float, before_hz: float, spacing: float, t: float) -> None:
        rate_before = before_hz if math.isfinite(before_hz) else self.asked_hz
        self._open = RateEpisode(
            message=self.message,
            start_s=start_s,
            rate_before_hz=rate_before,
            lowest_hz=1.0 / spacing,
            longest_gap_s=spacing,
            phase=self.phase,
        )
        self._since_open = [spacing]
        self.status = "low"
        log.warning(
            "%s: %.3f s without a sample at t = %.2f s (asked %.0f Hz, had %.1f Hz): asking for it again",
            self.message,
            spacing,
            start_s - (self._first_s or 0.0),
            self.asked_hz,
            rate_before,
        )
        self._last_request_s = -math.inf  # at once, whatever the bound
        self._request(t)

    def _follow(self, t: float, spacing: float) -> RateStatus:
        episode = self._open
        assert episode is not None
        self._since_open.append(spacing)
        if spacing > episode.longest_gap_s:
            episode.longest_gap_s = spacing
            episode.lowest_hz = 1.0 / spacing
        recent = self._since_open[-RECOVERY_SPACINGS:]
        if len(self._since_open) > RECOVERY_SPACINGS and _median(recent) <= 1.0 / self.floor_hz:
            episode.end_s = t
            self.episodes.append(episode)
            self._open = None
            self.status = "ok"
            log.info(
                "%s back above %.0f Hz at t = %.2f s after %.2f s (%d request(s))",
                self.message,
                self.floor_hz,
                t - (self._first_s or 0.0),
                t - episode.start_s,
                episode.requests,
            )
            return self.status
        if t - episode.start_s > self.grace_s:
            if self.status != "lost":
                self.episodes.append(episode)
            self.status = "lost"
            return self.status
        if t - self._last_request_s >= self._rerequest_s:
            self._request(t)
        return self.status

    def _request(self, t: float) -> None:
        self._last_request_s = t
        for message, rate in ((self.message, self.asked_hz), *self._also.items()):
            try:
                self._link.request_rate(message, rate)
            except (LinkError, CommandRejectedError) as exc:
                # the grace decides; a refusal or a lost answer here is one more reason it may not come back
                self.request_errors.append(f"{message}: {exc}")
                log.warning("asking for %s at %g Hz again failed: %s", message, rate, exc)
        self.requests += 1
        if self._open is not None:
            self._open.requests += 1

    @property
    def episode_open(self) -> bool:
        """Whether the message is coming too slowly now (an episode begun and not yet over)."""
        return self._open is not None

    def restart(self) -> None:
        """Samples were dropped on purpose (a backlog flushed): forget the last one, so that the spacing to the
        next is not taken for the stream's (an open episode goes on)."""
        self._times.clear()

    def close(self) -> list[RateEpisode]:
        """End the watch: an open episode is kept (``end_s`` None); returns every episode."""
        if self._open is not None and self.status != "lost":
            self.episodes.append(self._open)
        self._open = None
        return self.episodes

    # ------------------------------------------------------------------ words
    def lost_message(self) -> str:
        """Why the status is ``"lost"``, with the cause and the cure (for ExperimentAbort)."""
        episode = self._open or (self.episodes[-1] if self.episodes else None)
        if episode is None:
            return f"{self.message} rate held"
        t0 = self._first_s or 0.0
        spacings = self._since_open or [episode.longest_gap_s]
        now_hz = 1.0 / float(np.median(spacings))
        errors = f"; the requests failed: {self.request_errors[-1]}" if self.request_errors else ""
        return (
            f"the {self.message} rate fell from {episode.rate_before_hz:.0f} Hz to {now_hz:.1f} Hz at t = "
            f"{episode.start_s - t0:.1f} s (vehicle time {episode.start_s:.3f} s) and did not come back "
            f"above {self.floor_hz:.0f} Hz within {self.grace_s:.1f} s although it was asked for {episode.requests} "
            f"time(s){errors}: {ROUTER_HINT}"
        )
