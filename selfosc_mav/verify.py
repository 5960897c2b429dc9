"""Closed-loop check of a tuned vehicle: a step in the hold mode against the model function's step response.

The step is guarded like the relay experiment (:mod:`selfosc_mav.experiment.relay_run`): it stops with a
:class:`VerificationAbort` when the pilot changes the mode or disarms, moves the stick of the stepped axis,
when the heartbeat or the telemetry is lost, or when the vehicle leaves its envelope. A depth step whose
target would leave the envelope is refused before it is sent (:func:`check_step_fits`).

What the override echo shows here: during the step we send no RC override, so RC_CHANNELS reports the
channel as the vehicle has it without us — neutral (1500 µs: ArduSub's boot override, our release's
neutral) or 0 (no receiver), unless a pilot moves a stick (a joystick's MANUAL_CONTROL becomes an override
inside ArduSub; an RC receiver reports its stick) or the channel latched a non-neutral value (ArduSub keeps
the last override when no receiver was ever seen). Each of these drives the vehicle in ALT_HOLD (a
deflected stick passes through as thrust), so a non-neutral echo on the stepped axis's channel, before or
during the step, stops it as ``pilot``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from selfosc_mav.axes import Axis, spec, wrap_pi
from selfosc_mav.config import HeaveProfile, VehicleProfile
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import CommandRejectedError, ConfigError, LinkError, SelfOscError
from selfosc_mav.link.base import MODE_ALT_HOLD, PWM_NEUTRAL_US, Sample, VehicleLink, heartbeat_loss_s
from selfosc_mav.results import Verification

log = logging.getLogger(__name__)

#: A depth target must stay this far inside the envelope [m] (the hold may overshoot a little).
DEPTH_TARGET_MARGIN_M = 0.5
#: Stick deflection from neutral taken as pilot input [µs]: below ArduSub's default dead zones (40 µs yaw,
#: 30 µs throttle, reference §3.1), so we stop before the vehicle acts on it.
PILOT_THRESHOLD_US = 25
#: ArduSub drops an attitude target 5 s after the last one: re-send the targets this often [s vehicle time].
TARGET_RESEND_S = 1.0
#: Copies of the step's target sent at its start (SET_ATTITUDE_TARGET / SET_POSITION_TARGET have no ACK; a
#: repeated identical target changes nothing on the vehicle).
TARGET_COPIES = 3
#: Heartbeat state and the pilot's stick are checked this often [s vehicle time] (every sample at ≤ 50 Hz).
CHECK_PERIOD_S = 0.02
#: RC_CHANNELS rate asked for during the step, to watch the pilot's stick [Hz].
ECHO_RATE_HZ = 10.0

#: LOCAL_POSITION_NED rate asked for during a depth step, to know ArduSub's home-vs-origin offset [Hz].
DEPTH_FRAME_RATE_HZ = 10.0
#: The step was refused before it was sent: its target would leave the envelope (no AbortReason member yet).
STEP_REFUSED = "step_refused"
ABORT_REASONS = (AbortReason.MODE_CHANGED, AbortReason.DISARMED, AbortReason.LINK_LOST, AbortReason.EXCURSION,
                 AbortReason.PILOT, STEP_REFUSED)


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


def step_guard(profile: VehicleProfile, axis: Axis) -> StepGuard:
    """The :class:`StepGuard` of ``axis`` from the vehicle profile's envelope and link settings."""
    ax = profile.for_axis(axis)
    if isinstance(ax, HeaveProfile):
        return StepGuard(channel=ax.channel, min_depth_m=ax.min_depth_m, max_depth_m=ax.max_depth_m,
                         link_timeout_s=profile.link.link_timeout_s)
    return StepGuard(channel=ax.channel, max_excursion_rad=ax.max_excursion_rad,
                     link_timeout_s=profile.link.link_timeout_s)


def default_step(axis: Axis) -> float:
    """30° heading or 1 m down (the axis's ``default_verify_step_si``)."""
    return spec(axis).default_verify_step_si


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


class _GuardedStep:
    """One guarded step: the checks made at every sample."""

    def __init__(self, link: VehicleLink, axis: Axis, guard: StepGuard, timeout_s: float) -> None:
        self.link, self.axis, self.guard, self.timeout_s = link, axis, guard, timeout_s
        self.spec = spec(axis)
        self.moved = False
        self.step = 0.0
        self.echoes_seen = 0
        self.watch_from_s: float | None = None
        self.start_value: float | None = None
        self.checked_at_s: float | None = None

    def abort(self, reason: AbortReason | str, message: str) -> VerificationAbort:
        return VerificationAbort(reason, f"verification step aborted ({reason}): {message}", moved=self.moved)

    def next(self) -> Sample:
        try:
            sample = self.link.next_sample(self.axis, self.timeout_s)
        except LinkError as exc:
            raise self.abort(AbortReason.LINK_LOST, f"telemetry lost ({exc})") from exc
        self.check(sample)
        return sample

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


def verify_step_response(
    link: VehicleLink,
    axis: Axis,
    mf: ModelFunction,
    step: float,
    duration_s: float,
    threshold: float,
    settle_s: float = 2.0,
    timeout_s: float = 3.0,
    *,
    guard: StepGuard | None = None,
    expect_mode: int | None = None,
    notes: list[str] | None = None,
) -> Verification:
    """Step the hold mode's target and compare the normalized response with the model function's.

    Heading steps are positive (to starboard); depth steps go down by ``step`` metres (height −step).
    ALT_HOLD is entered, the vehicle settles for ``settle_s`` [s vehicle time], the target is sent (and
    re-sent every :data:`TARGET_RESEND_S`), and ``duration_s`` of response are recorded.

    Guards (``guard``; the default watches the axis's default channel with the default envelope): see
    :class:`StepGuard` and the module docstring. ``expect_mode``: the mode the vehicle must be in before the
    step (e.g. the one a previous step left); otherwise the pilot changed it and nothing is done.

    The mode found is put back afterwards, unless the step stopped because the pilot took over (mode change,
    disarm, stick) — theirs is kept — or the link was lost. After an excursion the target is set to where
    the vehicle is, then the mode is put back.

    Raises
    ------
    VerificationAbort
        With ``reason`` one of :data:`ABORT_REASONS`; ``moved`` tells whether the step target was sent.
    """
    s = spec(axis)
    g = guard or StepGuard(channel=s.default_channel)
    run = _GuardedStep(link, axis, g, timeout_s)
    try:
        status = link.status()
    except LinkError as exc:
        raise run.abort(AbortReason.LINK_LOST, f"vehicle heartbeat lost before the step ({exc})") from exc
    before = status.custom_mode
    if expect_mode is not None and before != expect_mode:
        raise run.abort(AbortReason.MODE_CHANGED, f"the vehicle is in mode {before}, not {expect_mode} as we left it: "
                                                  "the pilot has control, nothing more is done")
    if not status.armed:
        raise run.abort(AbortReason.DISARMED, "the vehicle is disarmed")
    try:
        link.request_rate("RC_CHANNELS", g.echo_rate_hz)
    except (CommandRejectedError, LinkError) as exc:
        log.warning("RC_CHANNELS not available (%s): pilot stick input is not watched", exc)
    link.channel_echoes(g.channel)  # drop the backlog; what counts is reported from the step's start on
    try:
        link.set_mode(MODE_ALT_HOLD)
    except CommandRejectedError as exc:
        raise run.abort(AbortReason.MODE_CHANGED, f"the vehicle refused ALT_HOLD ({exc})") from exc
    except LinkError as exc:
        raise run.abort(AbortReason.LINK_LOST, f"no answer to the ALT_HOLD request ({exc})") from exc
    restore_mode = True
    if not s.wrapped:
        try:
            link.request_depth_frame(DEPTH_FRAME_RATE_HZ)
        except LinkError as exc:
            log.warning("LOCAL_POSITION_NED not requested (%s): the depth target stays home-relative", exc)
    signed_step = step * s.measured_per_step
    times: list[float] = []
    response: list[float] = []
    try:
        link.flush_samples(axis)
        first = run.next()
        sample = first
        while sample.time_s - first.time_s < settle_s:
            sample = run.next()
        x0 = sample.value
        if not s.wrapped:  # a depth target must fit the envelope from where the vehicle is
            try:
                check_step_fits(axis, step, g, depth_m=-x0)
            except ConfigError as exc:
                raise run.abort(STEP_REFUSED, f"{exc}; the step was not sent") from exc
        if run.echoes_seen == 0:
            message = (f"no RC_CHANNELS report of RC {g.channel} arrived while settling: pilot stick input on it "
                       "is not watched during the step (mode changes and disarming still are)")
            log.warning(message)
            if notes is not None:
                notes.append(message)
        offset = link.depth_offset_m() if not s.wrapped else None
        if offset is not None and notes is not None:
            notes.append("depth target sent relative to the EKF origin (ArduSub ALT_HOLD's frame): relative_alt + "
                         f"LOCAL_POSITION_NED.z = {offset:+.3f} m")
        target = s.wrap(x0 + signed_step)

        def send_target() -> None:
            _send_target(link, axis, target)

        for _ in range(TARGET_COPIES):  # no ACK exists: a lost target would start the step a second late
            send_target()
        run.moved, run.step = True, step
        # The step starts now, in vehicle time: not at the last sample we handled, which lags behind when the
        # telemetry outruns us (a simulator faster than real time); the first fresh sample is "now".
        link.flush_samples(axis)
        sample = run.next()
        t0 = last_sent = sample.time_s
        while sample.time_s - t0 < duration_s:
            sample = run.next()
            moved = s.difference(sample.value, x0)
            times.append(sample.time_s - t0)
            response.append(moved / signed_step)
            if sample.time_s - last_sent >= TARGET_RESEND_S:  # ArduSub drops an attitude target after 5 s
                send_target()
                last_sent = sample.time_s
    except VerificationAbort as abort:
        if abort.reason in (AbortReason.PILOT, AbortReason.MODE_CHANGED, AbortReason.DISARMED,
                            AbortReason.LINK_LOST):
            restore_mode = False  # the pilot's mode is theirs; over a lost link a mode change cannot work
        if abort.reason == AbortReason.EXCURSION and abort.moved:
            _hold_here(link, axis)
        raise
    finally:
        if restore_mode:
            _restore_mode(link, before)
    t = np.asarray(times)
    y = np.asarray(response)
    ym = np.asarray(mf.step_response(t))
    nise = float(np.trapezoid((y - ym) ** 2, t) / np.trapezoid((1.0 - ym) ** 2, t))
    return Verification(
        step=step, nise=nise, passed=nise <= threshold, threshold=threshold, duration_s=duration_s,
        time_s=t.tolist(), response=y.tolist(), model_response=ym.tolist(),
    )


def _hold_here(link: VehicleLink, axis: Axis) -> None:
    """After an excursion: make the hold's target where the vehicle is, so it stops going further."""
    try:
        _send_target(link, axis, link.next_sample(axis, 1.0).value)
    except LinkError as exc:
        log.warning("could not set the hold target to the current %s after the excursion: %s", axis, exc)


def _restore_mode(link: VehicleLink, before: int) -> None:
    """Put back the mode found, if the vehicle is still in the ALT_HOLD we set (else the pilot chose)."""
    if before == MODE_ALT_HOLD:
        return
    try:
        if link.status().custom_mode == MODE_ALT_HOLD:
            link.set_mode(before)
    except LinkError as exc:
        log.warning("could not restore mode %d after verification: %s", before, exc)


def _send_target(link: VehicleLink, axis: Axis, measured: float) -> None:
    """Make ``measured`` (heading [rad], or height [m] up positive as measured) the hold mode's target."""
    if Axis(axis) is Axis.YAW:
        link.set_heading_target(wrap_pi(measured))
    else:
        link.set_depth_target(measured * spec(axis).measured_per_step)  # depth is down: −height
