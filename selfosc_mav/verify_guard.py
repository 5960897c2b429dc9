"""The guards of the verification step (:mod:`selfosc_mav.verify`): what stops it, checked at every sample.

The step is guarded like the relay experiment (:mod:`selfosc_mav.experiment.relay_run`): it stops with a
:class:`VerificationAbort` when the pilot changes the mode or disarms, moves the stick of the stepped axis,
when the heartbeat or the telemetry is lost, when the measurement rate cannot be held (a router or another
ground station resetting the stream rates: the rate is watched and asked for again, as in the experiment), or
when the vehicle leaves its envelope. A depth step whose target would leave the envelope is refused before it
is sent (:func:`check_step_fits`).

What the override echo shows here: against the lock-step simulator we hold the stepped channel at neutral during
the step (1500 µs, "no stick" to the hold; one override per sample, which keeps its vehicle time in step with
us; on a vehicle we hold none, :func:`selfosc_mav.verify.holds_neutral`), so RC_CHANNELS reports neutral,
unless a pilot moves a stick (a joystick's MANUAL_CONTROL becomes an override inside ArduSub, and the latest
override wins until our next one; an RC receiver reports its stick when nothing overrides it) or the channel
latched a non-neutral value. Each of these drives the vehicle in ALT_HOLD (a deflected stick passes through as
thrust), so a non-neutral echo on the stepped axis's channel, before or during the step, stops it as ``pilot``;
the echo is asked for at the telemetry rate (:func:`step_guard`), so a pilot's input between two of our
overrides is seen, as in the relay experiment. A mode change or a disarm always stops it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

from selfosc_mav.axes import Axis, spec
from selfosc_mav.config import HeaveProfile, VehicleProfile
from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import CommandRejectedError, ConfigError, LinkError, SelfOscError
from selfosc_mav.link.base import MODE_ALT_HOLD, PWM_NEUTRAL_US, Sample, VehicleLink, heartbeat_loss_s
from selfosc_mav.link.override import OverrideSession
from selfosc_mav.link.rate_watch import RateWatch

__all__ = ["ABORT_REASONS", "STEP_REFUSED", "GuardedStep", "StepGuard", "VerificationAbort", "check_step_fits",
           "step_guard"]

log = logging.getLogger(__name__)

#: A depth target must stay this far inside the envelope [m] (the hold may overshoot a little).
DEPTH_TARGET_MARGIN_M = 0.5
#: Stick deflection from neutral taken as pilot input [µs]: below ArduSub's default dead zones (40 µs yaw,
#: 30 µs throttle, reference §3.1), so we stop before the vehicle acts on it.
PILOT_THRESHOLD_US = 25
#: Heartbeat state and the pilot's stick are checked this often [s vehicle time] (every sample at ≤ 50 Hz).
CHECK_PERIOD_S = 0.02
#: RC_CHANNELS rate asked for during the step, to watch the pilot's stick [Hz].
ECHO_RATE_HZ = 10.0

#: How long the measurement stream may stay too slow during the step before it stops [s of vehicle time]: time
#: for a few re-requests (RateWatch, every 1 s), as in the relay experiment.
RATE_GRACE_S = 3.0

#: The step was refused before it was sent: its target would leave the envelope (no AbortReason member yet).
STEP_REFUSED = "step_refused"
ABORT_REASONS = (AbortReason.MODE_CHANGED, AbortReason.DISARMED, AbortReason.LINK_LOST, AbortReason.EXCURSION,
                 AbortReason.PILOT, AbortReason.TELEMETRY_RATE, STEP_REFUSED)


class VerificationAbort(SelfOscError, RuntimeError):
    """The verification step stopped before it finished (``reason`` one of :data:`ABORT_REASONS`).

    Not an :class:`~selfosc_mav.errors.ExperimentAbort`: that one promises that no parameter was written, and
    here the new gains were. ``moved`` tells whether the step target had been sent. ``parameters`` says, once
    the tuning pipeline has dealt with them, what the vehicle's parameters are now (e.g. "the previous gains
    were restored from backup-....parm"); empty when raised by :func:`verify_step_response` itself.
    """

    def __init__(self, reason: AbortReason | str, message: str, moved: bool = False, parameters: str = "") -> None:
        super().__init__(message)
        self.reason = reason
        self.moved = moved
        self.parameters = parameters


@dataclass(frozen=True)
class StepGuard:
    """Limits of the verification step (SI units; depths down positive [m], angles [rad])."""

    channel: int
    """RC channel of the stepped axis, watched for pilot input."""
    max_excursion_rad: float = math.pi / 2
    """Yaw: abort when the heading leaves the start by more than the step plus this."""
    min_depth_m: float = 0.5
    max_depth_m: float = 20.0
    link_timeout_s: float = 3.0
    depth_margin_m: float = DEPTH_TARGET_MARGIN_M
    pilot_threshold_us: int = PILOT_THRESHOLD_US
    echo_rate_hz: float = ECHO_RATE_HZ
    telemetry_rate_hz: float | None = None
    """Rate of the measurement message held during the step [Hz]: asked for at the start, watched on vehicle
    time and asked for again when it falls (a router may reset it at any time); None: not watched."""
    min_rate_fraction: float = 0.8
    """Floor of the watched rate, as a fraction of ``telemetry_rate_hz`` (the profile's ``min_rate_fraction``)."""
    rate_grace_s: float = RATE_GRACE_S


def step_guard(profile: VehicleProfile, axis: Axis, telemetry_rate_hz: float | None = None) -> StepGuard:
    """The :class:`StepGuard` of ``axis`` from the vehicle profile's envelope and link settings (the telemetry
    rate watched: ``telemetry_rate_hz``, else the profile's)."""
    ax, link = profile.for_axis(axis), profile.link
    rate = telemetry_rate_hz or link.telemetry_rate_hz
    # the echo at the telemetry rate: while the step holds the channel at neutral a pilot's stick shows only
    # between two of our overrides, as in the relay experiment (README "The pilot comes first")
    guard = StepGuard(channel=ax.channel, link_timeout_s=link.link_timeout_s, telemetry_rate_hz=rate,
                      min_rate_fraction=link.min_rate_fraction, echo_rate_hz=max(ECHO_RATE_HZ, rate))
    if isinstance(ax, HeaveProfile):
        return replace(guard, min_depth_m=ax.min_depth_m, max_depth_m=ax.max_depth_m)
    return replace(guard, max_excursion_rad=ax.max_excursion_rad)


def check_step_fits(axis: Axis, step: float, guard: StepGuard, depth_m: float | None = None,
                    source: str = "the verification step") -> None:
    """Refuse a step that cannot be made inside the envelope (ConfigError naming the numbers).

    Yaw: 0 < step < 180° (a larger heading step is ambiguous on the circle). Heave (the step goes down by
    ``step`` metres): without ``depth_m``, the step must fit between ``min_depth_m`` and ``max_depth_m``
    less the margin from the shallowest allowed start; with the current depth ``depth_m`` the target
    ``depth_m + step`` must be inside ``[min_depth_m, max_depth_m − margin]`` and the vehicle inside the
    envelope now.
    """
    if not math.isfinite(step) or step <= 0.0:
        raise ConfigError(f"{source} must be a finite number > 0, got {step!r}")
    if spec(axis).wrapped:
        if step >= math.pi:
            raise ConfigError(f"{source} of {math.degrees(step):.1f}° is not below 180°: a heading step that "
                              "large is ambiguous")
        return
    top, floor = guard.min_depth_m, guard.max_depth_m - guard.depth_margin_m
    where = (f"the envelope [{guard.min_depth_m:g}, {guard.max_depth_m:g}] m less a {guard.depth_margin_m:g} m "
             "margin")
    if depth_m is None:
        if top + step > floor:
            raise ConfigError(f"{source} of {step:g} m down cannot fit in {where}: even from {top:g} m it "
                              f"would reach {top + step:g} m (at most {max(floor - top, 0.0):g} m fits)")
        return
    if not guard.min_depth_m <= depth_m <= guard.max_depth_m:
        raise ConfigError(f"{source}: the vehicle is at {depth_m:.2f} m, outside the envelope "
                          f"[{guard.min_depth_m:g}, {guard.max_depth_m:g}] m")
    if depth_m + step > floor:
        raise ConfigError(f"{source} of {step:g} m down from {depth_m:.2f} m would reach {depth_m + step:.2f} m, "
                          f"beyond {where} (at most {max(floor - depth_m, 0.0):.2f} m fits from here)")


class GuardedStep:
    """One guarded step: the checks made at every sample."""

    def __init__(self, link: VehicleLink, axis: Axis, guard: StepGuard, timeout_s: float,
                 what: str = "verification step") -> None:
        self.link, self.axis, self.guard, self.timeout_s = link, axis, guard, timeout_s
        self.what = what
        """What is guarded, in the messages (e.g. "verification step", "depth approach")."""
        self.spec = spec(axis)
        self.moved = False
        self.step = 0.0
        self.echoes_seen = 0
        self.watch_from_s: float | None = None
        self.start_value: float | None = None
        self.checked_at_s: float | None = None
        self.rate: RateWatch | None = None
        self.session: OverrideSession | None = None
        """Holds the channel at neutral, answered at every checked sample (None: no override sent)."""
        self.pending: Sample | None = None

    def abort(self, reason: AbortReason | str, message: str) -> VerificationAbort:
        return VerificationAbort(reason, f"{self.what} aborted ({reason}): {message}", moved=self.moved)

    def next(self) -> Sample:
        """The next sample, checked; the previous one is answered first (:meth:`answer`)."""
        self.answer()
        try:
            sample = self.link.next_sample(self.axis, self.timeout_s)
        except LinkError as exc:
            raise self.abort(AbortReason.LINK_LOST, f"telemetry lost ({exc})") from exc
        self.check(sample)
        self.check_rate(sample)
        self.pending = sample
        return sample

    def answer(self) -> None:
        """Answer the last sample read with neutral on the held channel (one per sample, the lock-step rule).

        Not at once when read: a target the caller sends for that sample goes out before the answer, so a
        lock-step simulator (which waits for the answer) applies it at that very sample, every run alike.
        """
        if self.session is not None and self.pending is not None:
            self.session.answer(self.pending, {self.guard.channel: PWM_NEUTRAL_US})
        self.pending = None

    def watch_rate(self) -> None:
        """Ask for the measurement rate (a router may have reset it since the experiments) and watch it."""
        g = self.guard
        if g.telemetry_rate_hz is None:
            return
        message = self.spec.measurement_message
        try:
            self.link.request_rate(message, g.telemetry_rate_hz)
        except (CommandRejectedError, LinkError) as exc:
            log.warning("asking for %s at %g Hz before the step failed (%s); the rate is watched", message,
                        g.telemetry_rate_hz, exc)
        also = {"RC_CHANNELS": g.echo_rate_hz} if g.echo_rate_hz > 0 else {}
        self.rate = RateWatch(self.link, message, g.telemetry_rate_hz, min_fraction=g.min_rate_fraction,
                              grace_s=g.rate_grace_s, also=also)
        self.rate.phase = "verify"

    def flushed(self) -> None:
        """Samples were dropped on purpose (a backlog): the next spacing is not the stream's."""
        if self.rate is not None:
            self.rate.restart()

    def check_rate(self, sample: Sample) -> None:
        if self.rate is not None and self.rate.check(sample.time_s) == "lost":
            raise self.abort(AbortReason.TELEMETRY_RATE, self.rate.lost_message())

    def rate_notes(self, notes: list[str] | None, during: str = "the verification step") -> None:
        """Each rate episode of the step, in ``notes`` (the step's response has fewer samples there)."""
        if self.rate is None:
            return
        for ep in self.rate.close():
            back = "never came back" if ep.end_s is None else f"back after {ep.end_s - ep.start_s:.2f} s"
            text = (f"{ep.message} came too slowly during {during}: a {ep.longest_gap_s:.2f} s gap "
                    f"({ep.lowest_hz:.1f} Hz, {ep.rate_before_hz:.0f} Hz before), {back} ({ep.requests} "
                    "request(s)); a router or ground station is probably resetting the stream rates")
            log.warning("%s", text)
            if notes is not None:
                notes.append(text)

    def status_check(self) -> None:
        try:
            status = self.link.status()
        except LinkError as exc:
            raise self.abort(AbortReason.LINK_LOST, f"vehicle heartbeat lost ({exc})") from exc
        if status.heartbeat_age_s > heartbeat_loss_s(self.guard.link_timeout_s):
            raise self.abort(AbortReason.LINK_LOST, f"no vehicle heartbeat for {status.heartbeat_age_s:.1f} s")
        if not status.armed:
            raise self.abort(AbortReason.DISARMED, "the vehicle was disarmed (the pilot has control)")
        if status.custom_mode != MODE_ALT_HOLD:
            raise self.abort(AbortReason.MODE_CHANGED,
                             f"the vehicle left ALT_HOLD (now mode {status.custom_mode}); the pilot has control")

    def check(self, sample: Sample) -> None:
        if self.watch_from_s is None:
            self.watch_from_s, self.start_value = sample.time_s, sample.value
        if self.checked_at_s is None or sample.time_s - self.checked_at_s >= CHECK_PERIOD_S:
            self.checked_at_s = sample.time_s  # heartbeat and echo change slower than a 200 Hz telemetry
            self.status_check()
            self.check_pilot()
        if self.spec.wrapped:
            assert self.start_value is not None
            moved = abs(self.spec.difference(sample.value, self.start_value))
            limit = self.guard.max_excursion_rad + (abs(self.step) if self.moved else 0.0)
            if moved > limit:
                what = "the step plus " if self.moved else ""
                raise self.abort(AbortReason.EXCURSION,
                                 f"heading left its start by {math.degrees(moved):.1f}°, more than {what}the allowed "
                                 f"{math.degrees(self.guard.max_excursion_rad):.1f}°")
        else:
            depth = -sample.value
            g = self.guard
            if not g.min_depth_m <= depth <= g.max_depth_m:
                raise self.abort(AbortReason.EXCURSION,
                                 f"depth {depth:.2f} m is outside the allowed [{g.min_depth_m:g}, {g.max_depth_m:g}] m")

    def check_pilot(self) -> None:
        g = self.guard
        try:
            echoes = self.link.channel_echoes(g.channel)
        except LinkError:
            return  # the heartbeat and telemetry checks tell a lost link
        for echo in echoes:
            if self.watch_from_s is not None and echo.time_s < self.watch_from_s:
                continue  # reported before the step began (e.g. the tail of the relay experiment)
            self.echoes_seen += 1
            if echo.pwm_us != 0 and abs(echo.pwm_us - PWM_NEUTRAL_US) > g.pilot_threshold_us:
                raise self.abort(AbortReason.PILOT,
                                 f"RC {g.channel} reads {echo.pwm_us} µs while we send no override: the pilot moves "
                                 "the stick (or the channel holds a latched override)")
