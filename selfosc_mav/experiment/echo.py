"""The override echo: asking for RC_CHANNELS, recording the tuned channel's reports, watching them for a pilot.

The vehicle's report of the RC input it applies on the tuned channel (RC_CHANNELS) is checked at every
sample, in the settle and relay phases, against what we sent (:mod:`selfosc_mav.experiment.pilot`); another
GCS or a joystick commanding the channel aborts with reason ``"pilot"``. In the relay phase the reports are
also recorded, to time the command path (:mod:`selfosc_mav.ident.echo_delay`).

Without the echo the experiment cannot see the pilot, so it refuses to run blind (reason ``"no_echo"``)
unless the plan allows it (``require_pilot_watch = False``) or the profile turned the echo off
(``link.echo_rate_hz = 0``), in which case it warns and says so in the record.
"""

from __future__ import annotations

import logging

from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import CommandRejectedError, ExperimentAbort
from selfosc_mav.experiment.pilot import PilotWatch
from selfosc_mav.experiment.plan import ExperimentPlan
from selfosc_mav.experiment.record import Recorder
from selfosc_mav.link.base import Sample, VehicleLink

__all__ = ["ECHO_STALE_S", "EchoMonitor"]

log = logging.getLogger(__name__)

#: Without an echo newer than this [s of vehicle time] (or 20 report intervals, if longer), the pilot watch is
#: blind; at 20 % loss a gap of even 20 reports happens with probability 0.2^20.
ECHO_STALE_S = 1.0


class EchoMonitor:
    """The RC_CHANNELS echo of ``plan.channel`` during one experiment (module docstring)."""

    def __init__(self, link: VehicleLink, plan: ExperimentPlan) -> None:
        self._link = link
        self._plan = plan
        self._watch: PilotWatch | None = None
        self._watch_from_s: float | None = None

    def request(self, rec: Recorder) -> None:
        """Ask for RC_CHANNELS: its reports of our channel show pilot input and time the command path."""
        plan, record = self._plan, rec.record
        rate = plan.echo_rate_asked_hz
        if rate <= 0.0:
            self._blind(rec, "the profile turned the override echo off (link.echo_rate_hz = 0)", fatal=False)
            return
        try:
            self._link.request_rate("RC_CHANNELS", rate)
        except CommandRejectedError as exc:
            self._blind(rec, f"the vehicle refused RC_CHANNELS ({exc})")
            return
        record.echo_channel = plan.channel
        record.pilot_watch = True
        self._watch = PilotWatch(plan.channel, window_s=plan.pilot_window_s, mismatches=plan.pilot_mismatches)
        self._link.channel_echoes(plan.channel)  # start collecting now; what came before is not ours to judge

    def sent(self, time_s: float, pwm_us: int) -> None:
        """We answered the sample stamped ``time_s`` with ``pwm_us`` on the channel: tell the pilot watch."""
        if self._watch is not None:
            self._watch.sent(time_s, pwm_us)

    def collect(self, rec: Recorder, sample: Sample, keep: bool) -> None:
        """Fetch the new echoes, record them (``keep``: relay phase) and judge them for pilot input.

        Raises ExperimentAbort ``pilot`` on pilot input, ``no_echo`` when the reports stop (and the plan
        requires the watch).
        """
        channel = rec.record.echo_channel
        if channel is None:
            return
        echoes = self._link.channel_echoes(channel)
        if keep:
            for echo in echoes:
                rec.echo(echo.time_s, echo.pwm_us)
        watch = self._watch
        if watch is None:
            return
        pilot = watch.check(echoes)
        if pilot is not None:
            log.warning("%s", pilot.describe())
            raise ExperimentAbort(AbortReason.PILOT, pilot.describe())
        if self._watch_from_s is None:
            self._watch_from_s = sample.time_s
        newest = watch.last_echo_s if watch.last_echo_s is not None else self._watch_from_s
        stale = max(ECHO_STALE_S, 20.0 / self._plan.echo_rate_asked_hz)
        if sample.time_s - newest > stale:
            what = "no RC_CHANNELS report arrived" if watch.last_echo_s is None else "RC_CHANNELS reports stopped"
            self._blind(rec, f"{what} for {sample.time_s - newest:.1f} s of vehicle time")

    def _blind(self, rec: Recorder, why: str, fatal: bool = True) -> None:
        """The pilot watch cannot work: refuse (``require_pilot_watch``) or warn loudly and note it."""
        plan, record = self._plan, rec.record
        self._watch = None
        if fatal and plan.require_pilot_watch:
            raise ExperimentAbort(
                AbortReason.NO_ECHO,
                f"{why}: the experiment cannot see pilot input on RC{plan.channel} and will not fight a pilot "
                "blind; use a link that carries RC_CHANNELS, or set link.echo_rate_hz = 0 in the vehicle profile "
                "to run without the pilot watch",
            )
        note = (
            f"pilot input on RC{plan.channel} is NOT watched: {why}; a pilot's stick input would be fought, "
            "not yielded to (a mode change or disarming still stops the experiment)"
        )
        log.warning("%s", note)
        record.pilot_watch = False
        record.notes.append(note)
        rec.journal("pilot_watch", "notes")
