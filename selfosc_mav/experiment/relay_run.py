"""The relay (self-oscillation) experiment as a state machine, with safety aborts.

precheck → settle → relay → (steady | time limit) → neutral → release → restore mode.

Every sample of the measurement message is answered with one RC override (docs/contracts.md, lock-step
rule), so against the lock-step simulator the loop delay is exactly one sample. Any abort releases the
override at once, writes nothing to the vehicle, keeps the record, and raises
:class:`selfosc_mav.errors.ExperimentAbort`.

The pilot is yielded to: the vehicle's report of the RC input it applies on the tuned channel (RC_CHANNELS,
the override echo) is checked at every sample, in the settle and relay phases, against what we sent
(:mod:`selfosc_mav.experiment.pilot`); another GCS or a joystick commanding the channel aborts with reason
``"pilot"``. Without the echo the experiment cannot see the pilot, so it refuses to run blind (reason
``"no_echo"``) unless the profile turned the echo off (``link.echo_rate_hz = 0``), in which case it warns
and says so in the record.

The record is journaled while the experiment runs (``*.record.jsonl``, crash-safe) and written whole at
the end (``*.record.json``); see :mod:`selfosc_mav.experiment.record`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from selfosc_mav.errors import CommandRejectedError, ExperimentAbort, IdentificationError, LinkError
from selfosc_mav.experiment.pilot import PilotWatch
from selfosc_mav.experiment.record import RecordJournal, RunRecord, journal_path
from selfosc_mav.ident.estimators import estimate_parameters
from selfosc_mav.ident.limit_cycle import LimitCycle, LimitCycleTracker, analyze_limit_cycle, is_steady
from selfosc_mav.ident.relay import HysteresisRelay, RelaySettings
from selfosc_mav.link.base import (
    MODE_MANUAL,
    SAMPLE_MESSAGE,
    Axis,
    Sample,
    VehicleLink,
    command_to_pwm,
    heartbeat_loss_s,
    pwm_to_command,
)
from selfosc_mav.link.override import OverrideSession

log = logging.getLogger(__name__)

#: Requests of the telemetry rate (each followed by a measurement) before the experiment is refused.
RATE_ATTEMPTS = 2

APPROACH_MARGIN_M = 0.5  # how much further out than its start a vehicle approaching the depth envelope may go
#: Without an echo newer than this [s of vehicle time] (or 20 report intervals, if longer), the pilot watch is
#: blind; at 20 % loss a gap of even 20 reports happens with probability 0.2^20.
ECHO_STALE_S = 1.0


@dataclass(frozen=True)
class Envelope:
    """Where the vehicle may go during an experiment. Depths down positive [m]."""

    max_excursion_rad: float = math.pi / 2
    min_depth_m: float = 0.5
    max_depth_m: float = 20.0


@dataclass(frozen=True)
class ExperimentPlan:
    """One relay experiment on one axis (SI units; heading in rad, heave as height in m, up positive)."""

    axis: Axis
    channel: int
    relay: RelaySettings
    setpoint: float | None = None
    """Heading [rad] or height [m] (= −depth) to oscillate about; None = where the vehicle is after settling."""
    settle_s: float = 2.0
    max_duration_s: float = 60.0
    min_cycles: int = 4
    discard_cycles: int = 1
    steady_tol: float = 0.05
    envelope: Envelope = Envelope()
    telemetry_rate_hz: float = 200.0
    min_rate_fraction: float = 0.8
    link_timeout_s: float = 3.0
    arm_if_disarmed: bool = False
    rate_check_s: float = 1.0
    evidence_min_cycles: int | None = 3
    """Stop by evidence: after this many analysed cycles (beyond the discarded ones) stop as soon as the
    relative standard error (per-cycle std / √n / |mean|) of the describing-function α and drags is below
    ``evidence_rel_std``. None: stop only when steady (``min_cycles``, ``steady_tol``) or at the time limit."""
    evidence_rel_std: float = 0.01
    max_cycles: int | None = None
    """Stop after this many analysed cycles (beyond the discarded ones) whatever the evidence; None: no cap."""
    echo_rate_hz: float | None = None
    """RC_CHANNELS rate asked for, to record the override echo (command-path delay) and watch for pilot input;
    None: ``telemetry_rate_hz``; 0: do not ask (record none, and run without the pilot watch, warned)."""
    require_pilot_watch: bool = True
    """With the echo asked for (``echo_rate_hz`` not 0) but refused or not arriving: abort (reason
    ``"no_echo"``) rather than run without seeing the pilot. False: warn, note it in the record, go on."""
    pilot_window_s: float = 0.5
    """Least command-path allowance of the pilot watch [s of vehicle time] (PilotWatch ``window_s``)."""
    pilot_mismatches: int = 1
    """Echoes (distinct stamps, within 0.5 s) not explained by our commands that make pilot input. One: a
    pilot fighting a 100–200 Hz override stream shows in only a few reports (the latest override per
    channel wins, and ours come far more often), so waiting for a second one can take seconds."""


@dataclass(frozen=True)
class Progress:
    """What the experiment is doing, for a terminal line."""

    phase: str
    elapsed_s: float
    cycles: int
    amplitude: float | None
    period_s: float | None
    time_left_s: float


@dataclass(frozen=True)
class ExperimentResult:
    """A finished experiment: its record (already saved) and the limit cycle found in it."""

    record: RunRecord
    record_path: Path | None
    limit_cycle: LimitCycle
    stop_reason: str = "steady"
    """Why the relay stopped: "evidence" (estimates confident enough), "steady", "max_cycles" or "time_limit"."""
    release_confirmed: bool | None = None
    """Whether the vehicle confirmed the release of the override (None: the link cannot tell)."""


ProgressCallback = Callable[[Progress], None]


def wrap_angle(angle_rad: float) -> float:
    """Wrap to (−π, π]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


class RelayExperiment:
    """Runs one :class:`ExperimentPlan` on a :class:`VehicleLink`."""

    def __init__(
        self,
        link: VehicleLink,
        plan: ExperimentPlan,
        record_path: Path | None = None,
        progress: ProgressCallback | None = None,
    ) -> None:
        self._link = link
        self._plan = plan
        self._record_path = record_path
        self._progress = progress or (lambda _p: None)
        self._session: OverrideSession | None = None
        self._mode_before: int | None = None
        self._entered_envelope = False
        self._approach_from_m: float | None = None
        self._journal: RecordJournal | None = None
        self._watch: PilotWatch | None = None
        self._watch_from_s: float | None = None
        self._last_time_s: float | None = None

    def run(self) -> ExperimentResult:
        plan, link = self._plan, self._link
        record = RunRecord(
            axis=plan.axis,
            vehicle_system_id=link.identity.system_id,
            hysteresis=plan.relay.hysteresis,
            relay_amplitude=plan.relay.amplitude,
            relay_offset=plan.relay.offset,
            setpoint=plan.setpoint if plan.setpoint is not None else math.nan,
            started_utc=datetime.now(UTC).isoformat(timespec="seconds"),
        )
        if self._record_path is not None:
            self._journal = RecordJournal(journal_path(self._record_path), record)
        reason_aborted: str | None = None
        try:
            self._precheck(record)
            with OverrideSession(link, [plan.channel]) as session:
                self._session = session
                self._settle(record)
                cycle, reason = self._relay(record)
            record.outcome = "complete"
            record.message = f"{cycle.cycles_used} cycles, steady={cycle.steady}, stopped by {reason}"
            self._note_release(record)
            return ExperimentResult(record=record, record_path=self._record_path, limit_cycle=cycle,
                                    stop_reason=reason, release_confirmed=record.release_confirmed)
        except ExperimentAbort as abort:
            reason_aborted = abort.reason
            self._mark_aborted(record, abort.reason, str(abort))
            abort.args = (record.message,)  # with the release outcome when it was not confirmed
            abort.release_confirmed = record.release_confirmed
            raise
        except KeyboardInterrupt:
            self._mark_aborted(record, "interrupted", "interrupted by the user (Ctrl-C or SIGTERM)")
            raise
        except LinkError as exc:
            self._mark_aborted(record, "link_lost", f"link lost during the {plan.axis} experiment: {exc}")
            raise ExperimentAbort("link_lost", record.message, record.release_confirmed) from exc
        finally:
            if self._session is not None:
                self._session.release()  # idempotent; the session's exit already did it on every path
            if reason_aborted != "pilot":  # the pilot has the vehicle: leave its mode alone
                self._restore_mode(self._mode_before)
            self._save(record)

    # -- phases ---------------------------------------------------------------------------------------

    def _precheck(self, record: RunRecord) -> None:
        plan, link = self._plan, self._link
        status = link.status()
        self._mode_before = status.custom_mode
        if not status.armed:
            if not plan.arm_if_disarmed:
                raise ExperimentAbort("disarmed", "the vehicle is disarmed; arm it (or pass --arm) and try again")
            try:
                link.arm()
            except CommandRejectedError as exc:
                raise ExperimentAbort("disarmed", f"the vehicle refused to arm: {exc}") from exc
        if status.custom_mode != MODE_MANUAL:
            try:
                link.set_mode(MODE_MANUAL)
            except CommandRejectedError as exc:
                raise ExperimentAbort("mode_changed", f"the vehicle refused MANUAL mode: {exc}") from exc
        message = SAMPLE_MESSAGE[plan.axis]
        floor = plan.min_rate_fraction * plan.telemetry_rate_hz
        achieved = 0.0
        for attempt in range(1, RATE_ATTEMPTS + 1):
            # asked again once: a lost request, or messages still in flight at the old rate on a slow link,
            # must not refuse the run; a stream that stays slow (a router resetting rates) still does
            link.request_rate(message, plan.telemetry_rate_hz)
            achieved = link.measure_rate(message, plan.rate_check_s)
            if achieved >= floor:
                break
            log.warning("%s at %.1f Hz after request %d of %d (asked %.0f Hz)", message, achieved, attempt,
                        RATE_ATTEMPTS, plan.telemetry_rate_hz)
        record.telemetry_rate_hz = achieved
        if achieved < floor:
            raise ExperimentAbort(
                "telemetry_rate",
                f"the vehicle sends {message} at {achieved:.1f} Hz, below {plan.min_rate_fraction:.0%} of the "
                f"{plan.telemetry_rate_hz:.0f} Hz the experiment needs; use a faster link or lower "
                "telemetry_rate_hz in the vehicle profile",
            )
        log.info("%s at %.1f Hz (asked %.0f Hz)", message, achieved, plan.telemetry_rate_hz)
        self._request_echo(record)

    def _echo_rate_hz(self) -> float:
        plan = self._plan
        return plan.telemetry_rate_hz if plan.echo_rate_hz is None else plan.echo_rate_hz

    def _request_echo(self, record: RunRecord) -> None:
        """Ask for RC_CHANNELS: its reports of our channel show pilot input and time the command path."""
        plan = self._plan
        rate = self._echo_rate_hz()
        if rate <= 0.0:
            self._blind(record, "the profile turned the override echo off (link.echo_rate_hz = 0)", fatal=False)
            return
        try:
            self._link.request_rate("RC_CHANNELS", rate)
        except CommandRejectedError as exc:
            self._blind(record, f"the vehicle refused RC_CHANNELS ({exc})")
            return
        record.echo_channel = plan.channel
        record.pilot_watch = True
        self._watch = PilotWatch(plan.channel, window_s=plan.pilot_window_s, mismatches=plan.pilot_mismatches)
        self._link.channel_echoes(plan.channel)  # start collecting now; what came before is not ours to judge

    def _blind(self, record: RunRecord, why: str, fatal: bool = True) -> None:
        """The pilot watch cannot work: refuse (``require_pilot_watch``) or warn loudly and note it."""
        plan = self._plan
        self._watch = None
        if fatal and plan.require_pilot_watch:
            raise ExperimentAbort(
                "no_echo",
                f"{why}: the experiment cannot see pilot input on RC{plan.channel} and will not fight a pilot "
                "blind; use a link that carries RC_CHANNELS, or set link.echo_rate_hz = 0 in the vehicle profile "
                "to run without the pilot watch",
            )
        note = (f"pilot input on RC{plan.channel} is NOT watched: {why}; a pilot's stick input would be fought, "
                "not yielded to (a mode change or disarming still stops the experiment)")
        log.warning("%s", note)
        record.pilot_watch = False
        record.notes.append(note)
        if self._journal is not None:
            self._journal.update(pilot_watch=False, notes=list(record.notes))

    def _collect_echo(self, record: RunRecord, sample: Sample, keep: bool) -> None:
        """Fetch the new echoes, record them (``keep``: relay phase) and judge them for pilot input."""
        if record.echo_channel is None:
            return
        echoes = self._link.channel_echoes(record.echo_channel)
        if keep:
            for echo in echoes:
                record.echo_time_s.append(echo.time_s)
                record.echo_pwm_us.append(echo.pwm_us)
                if self._journal is not None:
                    self._journal.echo(echo.time_s, echo.pwm_us)
        watch = self._watch
        if watch is None:
            return
        pilot = watch.check(echoes)
        if pilot is not None:
            log.warning("%s", pilot.describe())
            raise ExperimentAbort("pilot", pilot.describe())
        if self._watch_from_s is None:
            self._watch_from_s = sample.time_s
        newest = watch.last_echo_s if watch.last_echo_s is not None else self._watch_from_s
        stale = max(ECHO_STALE_S, 20.0 / self._echo_rate_hz())
        if sample.time_s - newest > stale:
            what = "no RC_CHANNELS report arrived" if watch.last_echo_s is None else "RC_CHANNELS reports stopped"
            self._blind(record, f"{what} for {sample.time_s - newest:.1f} s of vehicle time")

    def _settle(self, record: RunRecord) -> None:
        plan = self._plan
        self._link.flush_samples(plan.axis)  # start from fresh samples, not a backlog from the rate check
        first = self._next()
        start = first.time_s
        sample = first
        while True:
            self._check(sample, reference=None)
            self._collect_echo(record, sample, keep=False)
            pwm = command_to_pwm(0.0)
            self._send(sample, pwm)
            self._append(record, sample.time_s, sample.value, sample.rate, 0.0, 0.0)
            elapsed = sample.time_s - start
            self._progress(Progress("settle", elapsed, 0, None, None, max(plan.settle_s - elapsed, 0.0)))
            if elapsed >= plan.settle_s:
                break
            sample = self._next()
        if plan.setpoint is None:
            record.setpoint = sample.value
        record.relay_start_index = len(record.time_s)
        if self._journal is not None:
            self._journal.update(setpoint=record.setpoint, relay_start_index=record.relay_start_index,
                                 echo_channel=record.echo_channel, telemetry_rate_hz=record.telemetry_rate_hz,
                                 pilot_watch=record.pilot_watch)

    def _relay(self, record: RunRecord) -> tuple[LimitCycle, str]:
        plan = self._plan
        relay = HysteresisRelay(plan.relay)
        tracker = LimitCycleTracker(plan.relay, plan.min_cycles, plan.steady_tol, plan.discard_cycles)
        setpoint = record.setpoint
        start: float | None = None
        while True:
            sample = self._next()
            self._check(sample, reference=setpoint)
            self._collect_echo(record, sample, keep=True)  # before deciding: a pilot gets no further relay command
            error = self._error(setpoint, sample.value)
            pwm = command_to_pwm(relay.update(error))
            self._send(sample, pwm)
            command = pwm_to_command(pwm)
            self._append(record, sample.time_s, sample.value, sample.rate, error, command)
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
                )
            )
            # The tracker's cheap test says when a full analysis is worth running; the analysis decides.
            if switched:
                if tracker.steady:
                    cycle = self._analyze(record)
                    if cycle is not None and cycle.steady:
                        return cycle, "steady"
                if self._evidence_enough(record, tracker.cycles):
                    cycle = self._analyze(record, min_cycles=plan.evidence_min_cycles)
                    if cycle is not None:
                        return cycle, "evidence"
                if plan.max_cycles is not None and tracker.cycles >= plan.discard_cycles + plan.max_cycles:
                    cycle = self._analyze(record, min_cycles=min(plan.min_cycles, plan.max_cycles))
                    if cycle is not None:
                        return cycle, "max_cycles"
            if elapsed >= plan.max_duration_s:
                limit_cycle = self._analyze(record)
                if limit_cycle is None:
                    raise ExperimentAbort(
                        "timeout",
                        f"no usable limit cycle after {elapsed:.1f} s of vehicle time ({tracker.switch_count} "
                        "relay switches); try a larger relay amplitude or a smaller hysteresis",
                    )
                log.warning("time limit reached before the limit cycle was steady; using %d cycles",
                            limit_cycle.cycles_used)
                return limit_cycle, "time_limit"

    # -- helpers --------------------------------------------------------------------------------------

    def _analyze(self, record: RunRecord, min_cycles: int | None = None) -> LimitCycle | None:
        i0 = record.relay_start_index
        try:
            return analyze_limit_cycle(
                record.time_s[i0:],
                record.error[i0:],
                record.command[i0:],
                settings=self._plan.relay,
                discard_cycles=self._plan.discard_cycles,
                min_cycles=min_cycles or self._plan.min_cycles,
                steady_tol=self._plan.steady_tol,
            )
        except IdentificationError:
            return None

    def _evidence_enough(self, record: RunRecord, cycles: int) -> bool:
        """Whether the estimates are already confident enough to stop (see ExperimentPlan.evidence_*).

        The relative standard error of the mean of the per-cycle describing-function estimates (eqs. 3–5)
        stands for the confidence: cheap enough to run at every cycle without delaying the relay.
        """
        plan = self._plan
        n_min = plan.evidence_min_cycles
        if n_min is None or cycles < plan.discard_cycles + n_min:
            return False
        cycle = self._analyze(record, min_cycles=n_min)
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

    def _error(self, setpoint: float, value: float) -> float:
        if self._plan.axis == "yaw":
            return wrap_angle(setpoint - value)
        return setpoint - value

    def _next(self) -> Sample:
        """The next sample; a non-finite one or vehicle time going back (a reboot) aborts: neither can be
        answered sensibly, and neither may enter the record."""
        sample = self._link.next_sample(self._plan.axis, timeout_s=self._plan.link_timeout_s)
        if not all(math.isfinite(x) for x in (sample.time_s, sample.value, sample.rate)):
            raise ExperimentAbort("bad_sample", f"the vehicle sent a {SAMPLE_MESSAGE[self._plan.axis]} sample that "
                                                f"is not a number (t={sample.time_s!r} s, value={sample.value!r}, "
                                                f"rate={sample.rate!r})")
        if self._last_time_s is not None and sample.time_s <= self._last_time_s:
            raise ExperimentAbort("link_lost", f"vehicle time went back from {self._last_time_s:.3f} s to "
                                               f"{sample.time_s:.3f} s (did the vehicle reboot?)")
        self._last_time_s = sample.time_s
        return sample

    def _send(self, sample: Sample, pwm: int) -> None:
        """Answer ``sample`` with one override (the lock-step rule of docs/contracts.md)."""
        assert self._session is not None
        if self._session.answer(sample, {self._plan.channel: pwm}) and self._watch is not None:
            self._watch.sent(sample.time_s, pwm)

    def _append(self, record: RunRecord, time_s: float, value: float, rate: float, error: float,
                command: float) -> None:
        record.append(time_s, value, rate, error, command)
        if self._journal is not None:
            self._journal.sample(time_s, value, rate, error, command)

    def _check(self, sample: Sample, reference: float | None) -> None:
        plan = self._plan
        if plan.axis == "yaw" and reference is not None:
            excursion = abs(wrap_angle(sample.value - reference))
            if excursion > plan.envelope.max_excursion_rad:
                raise ExperimentAbort(
                    "excursion",
                    f"heading left the setpoint by {math.degrees(excursion):.1f}°, more than the allowed "
                    f"{math.degrees(plan.envelope.max_excursion_rad):.1f}°",
                )
        if plan.axis == "heave":
            self._check_depth(-sample.value, relay_phase=reference is not None)
        status = self._link.status()
        if status.heartbeat_age_s > heartbeat_loss_s(plan.link_timeout_s):
            raise ExperimentAbort("link_lost", f"no vehicle heartbeat for {status.heartbeat_age_s:.1f} s")
        if not status.armed:
            raise ExperimentAbort("disarmed", "the vehicle was disarmed during the experiment")
        if status.custom_mode != MODE_MANUAL:
            raise ExperimentAbort(
                "mode_changed",
                f"the vehicle left MANUAL (now mode {status.custom_mode}); the pilot has control",
            )

    def _check_depth(self, depth: float, relay_phase: bool) -> None:
        """Depth envelope, down positive [m].

        Inside the envelope all is well; once the relay has brought the vehicle to its setpoint band (|e| ≤ x_a)
        inside the envelope, leaving the envelope aborts. A vehicle
        outside it before that (at the surface, or drifted out while settling at neutral) may approach: with a
        setpoint depth the relay drives it in, and it must not go more than APPROACH_MARGIN_M further out than
        it had drifted before the relay started. Going deeper than the floor of the envelope always aborts.
        """
        env = self._plan.envelope
        outside = max(env.min_depth_m - depth, depth - env.max_depth_m, 0.0)
        if outside == 0.0:
            if relay_phase and not self._entered_envelope:
                setpoint = self._plan.setpoint
                self._entered_envelope = (setpoint is None or self._approach_from_m is None
                                          or abs(setpoint + depth) <= self._plan.relay.hysteresis)
            return
        where = f"depth {depth:.2f} m is outside the allowed [{env.min_depth_m}, {env.max_depth_m}] m"
        if self._entered_envelope or depth > env.max_depth_m + APPROACH_MARGIN_M:
            raise ExperimentAbort("excursion", where)
        if self._plan.setpoint is None:
            raise ExperimentAbort("excursion", f"{where}; bring the vehicle inside or give a setpoint depth to "
                                               "approach")
        if not relay_phase or self._approach_from_m is None:
            if self._approach_from_m is None:
                log.info("%s: the relay will approach the setpoint depth %.2f m", where, -self._plan.setpoint)
            self._approach_from_m = max(self._approach_from_m or 0.0, outside)
        elif outside > self._approach_from_m + APPROACH_MARGIN_M:
            raise ExperimentAbort("excursion", f"{where} and moving away from it while approaching")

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
        text = (f"override release NOT confirmed: the vehicle did not report RC{ch} back at neutral; check that "
                "it is not still applying the last relay command (ArduSub latches an override without an RC "
                "receiver)")
        log.error("%s", text)
        record.notes.append(text)
        record.message = f"{record.message}; {text}"

    def _save(self, record: RunRecord) -> None:
        if self._record_path is None:
            return
        saved = False
        try:
            record.save(self._record_path)
            saved = True
        except OSError as exc:
            log.error("could not save the run record to %s: %s", self._record_path, exc)
        if self._journal is not None:
            if not saved:  # the journal is all there is: end it with the outcome
                self._journal.update(**{k: v for k, v in record.metadata().items()
                                        if k in ("outcome", "abort_reason", "message", "release_confirmed",
                                                 "notes", "pilot_watch")})
            self._journal.close(remove=saved)
