"""The relay (self-oscillation) experiment, top to bottom, with safety aborts.

precheck → (depth: to the setpoint in ALT_HOLD, :mod:`~selfosc_mav.experiment.approach`) → settle → relay →
(steady | evidence | max cycles | time limit) → neutral → release → restore mode → save.

Every sample of the measurement message is answered with one RC override (docs/contracts.md, lock-step
rule), so against the lock-step simulator the loop delay is exactly one sample. Every sample is checked
first (:mod:`selfosc_mav.experiment.guards`: envelope, heartbeat, armed, mode, bad or backward samples), and
the pilot is yielded to (:mod:`selfosc_mav.experiment.echo`: the override echo watched for pilot input).
Any abort releases the override at once, writes nothing to the vehicle, keeps the record, and raises
:class:`selfosc_mav.errors.ExperimentAbort`.

The record is journaled while the experiment runs (``*.record.jsonl``, crash-safe) and written whole at
the end (``*.record.json``); see :mod:`selfosc_mav.experiment.record`. The plan and the result are in
:mod:`selfosc_mav.experiment.plan`.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

from selfosc_mav.axes import spec
from selfosc_mav.enums import AbortReason, StopReason
from selfosc_mav.errors import CommandRejectedError, ExperimentAbort, IdentificationError, LinkError
from selfosc_mav.experiment.approach import start_at_setpoint, start_in_band
from selfosc_mav.experiment.echo import EchoMonitor
from selfosc_mav.experiment.guards import SampleGuard
from selfosc_mav.experiment.plan import ExperimentPlan, ExperimentResult, Progress, ProgressCallback
from selfosc_mav.experiment.record import Recorder, RunRecord
from selfosc_mav.ident.estimators import estimate_parameters
from selfosc_mav.ident.limit_cycle import LimitCycle, LimitCycleTracker, analyze_limit_cycle, is_steady
from selfosc_mav.ident.relay import HysteresisRelay
from selfosc_mav.link.base import MODE_MANUAL, Sample, VehicleLink, command_to_pwm, pwm_to_command
from selfosc_mav.link.override import OverrideSession
from selfosc_mav.link.rate_watch import ROUTER_HINT, RateWatch, longest_clear_stretch

__all__ = ["RelayExperiment"]

log = logging.getLogger(__name__)

#: Requests of the telemetry rate (each followed by a measurement) before the experiment is refused.
RATE_ATTEMPTS = 2
#: How long the measurement stream may stay too slow during the run before it aborts [s of vehicle time]
#: (or three oscillation periods, if longer): time for a few re-requests (RateWatch, every 1 s).
RATE_GRACE_S = 3.0
#: A chained experiment's record begins with this much of the one before [s of vehicle time]: the command history
#: the output-error fit reads before its first sample (delays and a thruster lag, well under a second).
CHAIN_HISTORY_S = 1.0


class RelayExperiment:
    """Runs one :class:`ExperimentPlan` on a :class:`VehicleLink`."""

    def __init__(
        self,
        link: VehicleLink,
        plan: ExperimentPlan,
        record_path: Path | None = None,
        progress: ProgressCallback | None = None,
        number: int = 1,
    ) -> None:
        self._link = link
        self._plan = plan
        self._number = number  # the experiment's number in the tune, for Progress (a chain counts on from it)
        self._record_path = record_path
        self._progress = progress or (lambda _p: None)
        self._guard = SampleGuard(link, plan)
        self._echo = EchoMonitor(link, plan)
        self._session: OverrideSession | None = None
        self._mode_before: int | None = None
        self._rate: RateWatch | None = None
        self._relay_setpoint: float | None = plan.setpoint
        """Where the relay oscillates (None: where the settle phase ends); heave may move it (start_in_band)."""

    def run(self) -> ExperimentResult:
        """Run the plan (module docstring); the experiment's result."""
        return self.run_chain()[0]

    def run_chain(self, then: Sequence[tuple[ExperimentPlan, Path | None]] = ()) -> list[ExperimentResult]:
        """Run the plan, then each plan of ``then`` chained to it in flight (issue 13: the tune's time).

        A chained experiment starts at the switch where the one before it stopped, with no release, no neutral
        and no settle: the relay takes the next plan's hysteresis and amplitude at once, keeps its output's sign
        and the same setpoint, and the first cycle after the change (the transient to the new limit cycle) is
        discarded as the first cycle from rest is (``discard_cycles``). Each experiment keeps its own record;
        a chained one begins with the last :data:`CHAIN_HISTORY_S` of the one before (the input history the fit
        reads, as a settle phase is) and says so in its notes; its relay phase (``relay_start_index``) starts one
        sample before the switch the one before stopped at, so that switch opens its first, discarded cycle.
        The plans of ``then`` must be of the same axis and channel. An abort in any experiment
        ends the chain: the records before it stay complete, its own is marked aborted, and the abort is
        raised as :meth:`run` raises it.
        """
        plan, link = self._plan, self._link
        for other, _ in then:
            if (other.axis, other.channel) != (plan.axis, plan.channel):
                raise ValueError("chained experiments must be of the same axis and channel")
        record = RunRecord(
            axis=plan.axis,
            vehicle_system_id=link.identity.system_id,
            hysteresis=plan.relay.hysteresis,
            relay_amplitude=plan.relay.amplitude,
            relay_offset=plan.relay.offset,
            setpoint=plan.setpoint if plan.setpoint is not None else math.nan,
            started_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        )
        rec = Recorder(record, self._record_path)
        recs = [rec]
        finished: list[tuple[Recorder, LimitCycle, StopReason]] = []
        reason_aborted: str | None = None
        try:
            self._precheck(rec)
            if plan.depth_start == "band" and not spec(plan.axis).wrapped:  # depth: where it is, if safe
                self._relay_setpoint = start_in_band(link, plan, rec.record)
                if self._relay_setpoint is not None:  # the envelope guard's approach rule is about this setpoint
                    self._guard = SampleGuard(link, replace(plan, setpoint=self._relay_setpoint))
                rec.journal("approach_s", "notes")
            elif start_at_setpoint(link, plan, rec.record):  # depth: to the setpoint in ALT_HOLD first (issue 13)
                rec.journal("approach_s", "notes")
            with OverrideSession(link, [plan.channel]) as session:
                self._session = session
                self._settle(rec)
                # low first: the first switch is then the one to high that opens a cycle (cycles run high → high,
                # limit_cycle), so no half period passes before the discarded cycle begins (issue 13's time)
                sign = -1
                for number, (next_plan, next_path) in enumerate([(plan, self._record_path), *then]):
                    if number > 0:
                        self._plan = next_plan
                        self._number += 1
                        # its own envelope, about the setpoint in use (the one before's inside it)
                        self._guard = SampleGuard(link, replace(next_plan, setpoint=rec.record.setpoint))
                        rec = self._chained(rec, next_plan, next_path)
                        recs.append(rec)
                    cycle, reason, sign = self._relay(rec, sign)
                    rec.record.outcome = "complete"
                    rec.record.message = f"{cycle.cycles_used} cycles, steady={cycle.steady}, stopped by {reason}"
                    finished.append((rec, cycle, reason))
            results = []
            for done, cycle, reason in finished:
                self._note_release(done.record)
                results.append(ExperimentResult(record=done.record, record_path=done.path, limit_cycle=cycle,
                                                stop_reason=reason, release_confirmed=done.record.release_confirmed))
            return results
        except ExperimentAbort as abort:
            reason_aborted = abort.reason
            self._mark_aborted(rec.record, abort.reason, str(abort))
            abort.args = (rec.record.message,)  # with the release outcome when it was not confirmed
            abort.release_confirmed = rec.record.release_confirmed
            raise
        except KeyboardInterrupt:
            self._mark_aborted(rec.record, AbortReason.INTERRUPTED, "interrupted by the user (Ctrl-C or SIGTERM)")
            raise
        except LinkError as exc:
            self._mark_aborted(rec.record, AbortReason.LINK_LOST,
                               f"link lost during the {plan.axis} experiment: {exc}")
            raise ExperimentAbort(AbortReason.LINK_LOST, rec.record.message, rec.record.release_confirmed) from exc
        finally:
            if self._session is not None:
                self._session.release()  # idempotent; the session's exit already did it on every path
            if reason_aborted != AbortReason.PILOT:  # the pilot has the vehicle: leave its mode alone
                self._restore_mode(self._mode_before)
            self._close_rate_watch(recs)
            for each in recs:
                if each is not rec and each.record.release_confirmed is None:
                    self._note_release(each.record)  # a chain ended by a later abort: the earlier ones' release
                each.save()

    def _chained(self, before: Recorder, plan: ExperimentPlan, path: Path | None) -> Recorder:
        """The record of an experiment chained to ``before`` (:meth:`run_chain`), its history copied in."""
        prev = before.record
        record = RunRecord(
            axis=plan.axis, vehicle_system_id=prev.vehicle_system_id, hysteresis=plan.relay.hysteresis,
            relay_amplitude=plan.relay.amplitude, relay_offset=plan.relay.offset, setpoint=prev.setpoint,
            started_utc=datetime.now(UTC).isoformat(timespec="seconds"), telemetry_rate_hz=prev.telemetry_rate_hz,
            echo_channel=prev.echo_channel, pilot_watch=prev.pilot_watch,
        )  # fmt: skip
        rec = Recorder(record, path)
        t_end = prev.time_s[-1]
        first = next(i for i, t in enumerate(prev.time_s) if t >= t_end - CHAIN_HISTORY_S)
        for i in range(first, len(prev.time_s)):
            rec.sample(prev.time_s[i], prev.value[i], prev.rate[i], prev.error[i], prev.command[i])
        # The switch the previous experiment stopped at (its last sample) opens this one's first, discarded cycle:
        # the relay phase starts one sample before it, so no half period is lost waiting for a switch of our own.
        level = [u - prev.relay_offset for u in prev.command[-2:]]
        handover = len(level) == 2 and level[0] * level[1] < 0.0
        record.relay_start_index = len(record.time_s) - (2 if handover else 0)
        text = (f"chained to the experiment before it in flight (x_a {prev.hysteresis:.4g} → "
                f"{plan.relay.hysteresis:.4g}, C {prev.relay_amplitude:.3g} → {plan.relay.amplitude:.3g}, same "
                f"setpoint): the samples before the relay start are that experiment's last "
                f"{t_end - prev.time_s[first]:.2f} s")
        log.info("%s", text)
        record.notes.append(text)
        rec.journal("setpoint", "relay_start_index", "echo_channel", "telemetry_rate_hz", "pilot_watch", "notes")
        return rec

    # -- phases ---------------------------------------------------------------------------------------

    def _precheck(self, rec: Recorder) -> None:
        plan, link = self._plan, self._link
        status = link.status()
        self._mode_before = status.custom_mode
        if not status.armed:
            if not plan.arm_if_disarmed:
                raise ExperimentAbort(
                    AbortReason.DISARMED, "the vehicle is disarmed; arm it (or pass --arm) and try again"
                )
            try:
                link.arm()
            except CommandRejectedError as exc:
                raise ExperimentAbort(AbortReason.DISARMED, f"the vehicle refused to arm: {exc}") from exc
        if status.custom_mode != MODE_MANUAL:
            try:
                link.set_mode(MODE_MANUAL)
            except CommandRejectedError as exc:
                raise ExperimentAbort(AbortReason.MODE_CHANGED, f"the vehicle refused MANUAL mode: {exc}") from exc
        message = spec(plan.axis).measurement_message
        floor = plan.min_rate_fraction * plan.telemetry_rate_hz
        achieved = 0.0
        for attempt in range(1, RATE_ATTEMPTS + 1):
            # asked again once: a lost request, or messages still in flight at the old rate on a slow link,
            # must not refuse the run; a stream that stays slow (a router resetting rates) still does
            link.request_rate(message, plan.telemetry_rate_hz)
            achieved = link.measure_rate(message, plan.rate_check_s)
            if achieved >= floor:
                break
            log.warning(
                "%s at %.1f Hz after request %d of %d (asked %.0f Hz)",
                message,
                achieved,
                attempt,
                RATE_ATTEMPTS,
                plan.telemetry_rate_hz,
            )
        rec.record.telemetry_rate_hz = achieved
        if achieved < floor:
            raise ExperimentAbort(
                AbortReason.TELEMETRY_RATE,
                f"the vehicle sends {message} at {achieved:.1f} Hz, below {plan.min_rate_fraction:.0%} of the "
                f"{plan.telemetry_rate_hz:.0f} Hz the experiment needs: the link may be too slow (use a faster one), "
                f"or {ROUTER_HINT}",
            )
        log.info("%s at %.1f Hz (asked %.0f Hz)", message, achieved, plan.telemetry_rate_hz)
        self._echo.request(rec)

    def _settle(self, rec: Recorder) -> None:
        """Neutral command for ``plan.settle_s`` of vehicle time; the setpoint defaults to where it ends."""
        plan, record = self._plan, rec.record
        self._link.flush_samples(plan.axis)  # start from fresh samples, not a backlog from the rate check
        self._rate = self._new_rate_watch(rec)
        sample = self._guard.next_sample()
        start = sample.time_s
        while True:
            self._watch_rate(rec, sample)
            self._guard.check(sample, reference=None)
            self._echo.collect(rec, sample, keep=False)
            self._send(sample, command_to_pwm(0.0))
            rec.sample(sample.time_s, sample.value, sample.rate, 0.0, 0.0)
            elapsed = sample.time_s - start
            self._progress(Progress("settle", elapsed, 0, None, None, max(plan.settle_s - elapsed, 0.0),
                                    self._number))
            if elapsed >= plan.settle_s:
                break
            sample = self._guard.next_sample()
        record.setpoint = sample.value if self._relay_setpoint is None else self._relay_setpoint
        record.relay_start_index = len(record.time_s)
        rec.journal("setpoint", "relay_start_index", "echo_channel", "telemetry_rate_hz", "pilot_watch")

    def _relay(self, rec: Recorder, sign: int = -1) -> tuple[LimitCycle, StopReason, int]:
        """The relay on the error about the setpoint, until a stop rule holds (ExperimentPlan); the limit cycle,
        why it stopped, and the relay's output sign at the end (``sign``: at the start, for a chain)."""
        plan, record = self._plan, rec.record
        axis = spec(plan.axis)
        relay = HysteresisRelay(plan.relay, initial_sign=sign)
        tracker = LimitCycleTracker(plan.relay, plan.min_cycles, plan.steady_tol, plan.discard_cycles,
                                    extend_while_drifting=plan.extend_while_drifting)  # fmt: skip
        setpoint = record.setpoint
        for i in range(record.relay_start_index, len(record.time_s)):  # a chain's handover switch (_chained)
            tracker.add(record.time_s[i], record.error[i], record.command[i])
        start: float | None = None
        if self._rate is not None:
            self._rate.phase = "relay"
        while True:
            sample = self._guard.next_sample()
            self._watch_rate(rec, sample, tracker.periods[-1] if tracker.cycles else None)
            self._guard.check(sample, reference=setpoint)
            self._echo.collect(rec, sample, keep=True)  # before deciding: a pilot gets no further relay command
            error = axis.error(setpoint, sample.value)
            pwm = command_to_pwm(relay.update(error))
            self._send(sample, pwm)
            command = pwm_to_command(pwm)
            rec.sample(sample.time_s, sample.value, sample.rate, error, command)
            if start is None:
                start = sample.time_s
            elapsed = sample.time_s - start
            switched = tracker.add(sample.time_s, error, command)
            self._progress(
                Progress(
                    "relay",
                    elapsed,
                    tracker.cycles,
                    tracker.amplitudes[-1] if tracker.cycles else None,
                    tracker.periods[-1] if tracker.cycles else None,
                    max(plan.max_duration_s - elapsed, 0.0),
                    self._number,
                )
            )
            # The tracker's cheap test says when a full analysis is worth running; the analysis decides.
            # A drifting cycle (issue 13) holds every stop but the time limit.
            # The short stops (evidence, max_cycles: two or three cycles) count only cycles clear of telemetry
            # gaps, which the identification leaves out; the steady rule's min_cycles over the whole relay phase
            # stays, so a router resetting the rates every few seconds still lets the experiment end.
            if switched and not tracker.hold_stop:
                if tracker.steady:
                    cycle = self._analyze(record)
                    if cycle is not None and cycle.steady:
                        return cycle, StopReason.STEADY, relay.sign
                clear = self._clear_span(record)
                if clear is not None and self._evidence_enough(record, tracker.cycles, span=clear):
                    cycle = self._analyze(record, min_cycles=plan.evidence_min_cycles, span=clear)
                    if cycle is not None:
                        return cycle, StopReason.EVIDENCE, relay.sign
                if (clear is not None and plan.max_cycles is not None
                        and tracker.cycles >= plan.discard_cycles + plan.max_cycles):
                    cycle = self._analyze(record, min_cycles=min(plan.min_cycles, plan.max_cycles), span=clear)
                    if cycle is not None:
                        return cycle, StopReason.MAX_CYCLES, relay.sign
            if elapsed >= plan.max_duration_s:
                limit_cycle = self._analyze(record)
                if limit_cycle is None:
                    raise ExperimentAbort(
                        AbortReason.TIMEOUT,
                        f"no usable limit cycle after {elapsed:.1f} s of vehicle time ({tracker.switch_count} "
                        "relay switches); try a larger relay amplitude or a smaller hysteresis",
                    )
                log.warning(
                    "time limit reached before the limit cycle was steady; using %d cycles", limit_cycle.cycles_used
                )
                drift_note = tracker.drift_note(f"the {plan.axis} limit cycle")
                if drift_note is not None:  # issue 13: it never became stationary
                    log.warning("%s", drift_note)
                    record.notes.append(drift_note)
                return limit_cycle, StopReason.TIME_LIMIT, relay.sign

    # -- helpers --------------------------------------------------------------------------------------

    def _new_rate_watch(self, rec: Recorder) -> RateWatch:
        """The rate watch of the measurement message for the rest of the run (with the echo, if asked for)."""
        plan = self._plan
        also = {"RC_CHANNELS": plan.echo_rate_asked_hz} if rec.record.echo_channel is not None else {}
        watch = RateWatch(
            self._link,
            spec(plan.axis).measurement_message,
            plan.telemetry_rate_hz,
            min_fraction=plan.min_rate_fraction,
            grace_s=RATE_GRACE_S,
            also=also,
        )
        watch.phase = "settle"
        return watch

    def _watch_rate(self, rec: Recorder, sample: Sample, period_s: float | None = None) -> None:
        """Feed the rate watch; journal a finished episode; abort ``telemetry_rate`` if it cannot be held."""
        watch = self._rate
        if watch is None:
            return
        if period_s is not None:
            watch.grace_s = max(RATE_GRACE_S, 3.0 * period_s)
        status = watch.check(sample.time_s)
        if len(watch.episodes) != len(rec.record.rate_episodes):
            rec.record.rate_episodes = list(watch.episodes)
            rec.journal("rate_episodes")
        if status == "lost":
            raise ExperimentAbort(AbortReason.TELEMETRY_RATE, watch.lost_message())

    def _close_rate_watch(self, recs: Sequence[Recorder]) -> None:
        """Put the rate episodes in the records (a chain's: each the episodes overlapping its time, the first also
        those before it); each in the relay phase also in its notes (it shaped the data)."""
        watch = self._rate
        if watch is None:
            return
        episodes = list(watch.close())
        for number, rec in enumerate(recs):
            record = rec.record
            t0 = record.time_s[0] if record.time_s else 0.0
            t1 = record.time_s[-1] if record.time_s else math.inf
            record.rate_episodes = [ep for ep in episodes if len(recs) == 1 or (
                ep.start_s <= t1 and (number == 0 or ep.end_s is None or ep.end_s >= t0))]
            for ep in record.rate_episodes:
                if ep.phase != "relay":
                    continue
                back = "never came back" if ep.end_s is None else f"back after {ep.end_s - ep.start_s:.2f} s"
                record.notes.append(
                    f"{ep.message} came too slowly in the relay phase: a {ep.longest_gap_s:.2f} s gap at t = "
                    f"{ep.start_s - t0:.1f} s ({ep.lowest_hz:.1f} Hz, {ep.rate_before_hz:.0f} Hz before), {back} "
                    f"({ep.requests} request(s)); the cycles around it have fewer samples. Another ground station "
                    "or a router is probably resetting the stream rates (README: Tuning a real vehicle)"
                )
            if record.rate_episodes:
                rec.journal("rate_episodes", "notes")

    def _clear_span(self, record: RunRecord) -> tuple[int, int] | None:
        """The samples the short stop rules analyse, ``record`` indices [start, end): the relay phase, or its longest
        stretch clear of telemetry gaps, the one the identification keeps (analysis.clear_of_rate_episodes), so
        that a stop never counts cycles the identification leaves out; None while the telemetry is coming too
        slowly."""
        i0, n = record.relay_start_index, len(record.time_s)
        watch = self._rate
        if watch is None or n <= i0:
            return i0, n
        if watch.episode_open:
            return None
        episodes = [ep for ep in watch.episodes if ep.end_s is not None]
        clear = longest_clear_stretch(episodes, record.time_s[i0], record.time_s[-1])
        if clear is None:
            return None
        a, b = clear
        return bisect.bisect_left(record.time_s, a, lo=i0), bisect.bisect_right(record.time_s, b, lo=i0)

    def _analyze(self, record: RunRecord, min_cycles: int | None = None,
                 discard: int | None = None, span: tuple[int, int] | None = None) -> LimitCycle | None:  # fmt: skip
        i0, i1 = (record.relay_start_index, len(record.time_s)) if span is None else span
        try:
            return analyze_limit_cycle(
                record.time_s[i0:i1],
                record.error[i0:i1],
                record.command[i0:i1],
                settings=self._plan.relay,
                discard_cycles=self._plan.discard_cycles if discard is None else discard,
                min_cycles=min_cycles or self._plan.min_cycles,
                steady_tol=self._plan.steady_tol,
            )
        except IdentificationError:
            return None

    def _evidence_enough(self, record: RunRecord, cycles: int, discard: int | None = None,
                         span: tuple[int, int] | None = None) -> bool:
        """Whether the estimates are already confident enough to stop (see ExperimentPlan.evidence_*).

        The relative standard error of the mean of the per-cycle describing-function estimates (eqs. 3–5)
        stands for the confidence: cheap enough to run at every cycle without delaying the relay.
        """
        plan = self._plan
        n_min = plan.evidence_min_cycles
        discard = plan.discard_cycles if discard is None else discard
        if n_min is None or cycles < discard + n_min:
            return False
        cycle = self._analyze(record, min_cycles=n_min, discard=discard, span=span)
        if cycle is None:
            return False
        try:
            est = estimate_parameters(cycle, plan.relay)
        except IdentificationError:
            return False
        root_n = math.sqrt(est.cycles_used)
        for value, std in ((est.alpha, est.alpha_std), (est.k_lin, est.k_lin_std), (est.k_quad, est.k_quad_std)):
            if value == 0.0 or std / root_n / abs(value) > plan.evidence_rel_std:
                return False
        # the paper's estimates assume a settled oscillation: ask for the period and amplitude to be steady
        # over the cycles used, with the same tolerance as the steady-state test
        return bool(is_steady(cycle.periods, cycle.amplitudes, n_min, plan.steady_tol)) if n_min >= 2 else True

    def _send(self, sample: Sample, pwm: int) -> None:
        """Answer ``sample`` with one override (the lock-step rule of docs/contracts.md)."""
        assert self._session is not None
        if self._session.answer(sample, {self._plan.channel: pwm}):
            self._echo.sent(sample.time_s, pwm)

    def _restore_mode(self, mode_before: int | None) -> None:
        """Put back the mode the experiment found, unless the pilot took over (then leave theirs)."""
        if mode_before is None or mode_before == MODE_MANUAL:
            return
        try:
            status = self._link.status()
            if status.custom_mode == MODE_MANUAL:
                self._link.set_mode(mode_before)
        except (LinkError, CommandRejectedError) as exc:
            log.warning("could not restore mode %d: %s", mode_before, exc)

    def _mark_aborted(self, record: RunRecord, reason: str, message: str) -> None:
        record.outcome = "aborted"
        record.abort_reason = reason
        record.message = message
        self._note_release(record)

    def _note_release(self, record: RunRecord) -> None:
        """Put the release outcome in the record; an unconfirmed one also in its message, loudly."""
        if self._session is None:
            return
        confirmed = self._session.release_confirmed  # True/False once released
        record.release_confirmed = confirmed
        if confirmed is not False:
            return
        ch = self._plan.channel
        text = (
            f"override release NOT confirmed: the vehicle did not report RC{ch} back at neutral; check that "
            "it is not still applying the last relay command (ArduSub latches an override without an RC "
            "receiver)"
        )
        log.error("%s", text)
        record.notes.append(text)
        record.message = f"{record.message}; {text}"
