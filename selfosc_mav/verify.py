"""Closed-loop check of a tuned vehicle: a step in the hold mode against the model function's step response.

The step is guarded (:mod:`selfosc_mav.verify_guard`: pilot, mode, heartbeat, telemetry and its rate, the
envelope); a depth step whose target would leave the envelope is refused before it is sent
(:func:`~selfosc_mav.verify_guard.check_step_fits`).
"""

from __future__ import annotations

import logging
from contextlib import ExitStack

import numpy as np

from selfosc_mav.axes import Axis, spec, wrap_pi
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import CommandRejectedError, ConfigError, LinkError
from selfosc_mav.link.base import MODE_ALT_HOLD, LockstepProbe, VehicleLink
from selfosc_mav.link.override import OverrideSession
from selfosc_mav.results import Verification
from selfosc_mav.verify_guard import (
    ABORT_REASONS,
    STEP_REFUSED,
    GuardedStep,
    StepGuard,
    VerificationAbort,
    check_step_fits,
    step_guard,
)

__all__ = ["ABORT_REASONS", "STEP_REFUSED", "StepGuard", "VerificationAbort", "check_step_fits", "default_step",
           "holds_neutral", "step_guard", "verify_step_response"]

log = logging.getLogger(__name__)

#: ArduSub drops an attitude target 5 s after the last one: re-send the targets this often [s vehicle time].
TARGET_RESEND_S = 1.0
#: Copies of the step's target sent at its start (SET_ATTITUDE_TARGET / SET_POSITION_TARGET have no ACK; a
#: repeated identical target changes nothing on the vehicle).
TARGET_COPIES = 3
#: LOCAL_POSITION_NED rate asked for during a depth step, to know ArduSub's home-vs-origin offset [Hz].
DEPTH_FRAME_RATE_HZ = 10.0


def holds_neutral(link: VehicleLink) -> bool:
    """Whether the verification step holds a neutral RC override on its channel: only against the lock-step
    simulator (the link says so from AUTOPILOT_VERSION, :class:`~selfosc_mav.link.base.LockstepProbe`).

    On a vehicle our override would take the channel from the pilot: ArduSub's RC_CHANNELS_OVERRIDE and a
    joystick's MANUAL_CONTROL (joystick.cpp transform_manual_control_to_rc_override) write the same override
    slots (RC_Channels::set_override), the latest writer winning, so a joystick's stick would act only between
    two of our 200 Hz neutrals; and an RC receiver's stick does not act at all, nor show in RC_CHANNELS (which
    reports the override), so the pilot watch could not see it. Without our override the hold sees "no
    stick", as the step needs, and RC_CHANNELS reports whatever the pilot gives (README "The pilot comes first").
    """
    if not isinstance(link, LockstepProbe):
        return False
    try:
        return link.lockstep_simulator()
    except LinkError as exc:
        log.info("could not ask whether the vehicle is a lock-step simulator (%s): no override held", exc)
        return False


def default_step(axis: Axis) -> float:
    """30° heading or 1 m down (the axis's ``default_verify_step_si``)."""
    return spec(axis).default_verify_step_si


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
    the vehicle is, then the mode is put back. When the telemetry rate cannot be held (a router resetting the
    stream rates) the target is set to where the vehicle is and the vehicle stays in its hold (ALT_HOLD).

    Raises
    ------
    VerificationAbort
        With ``reason`` one of :data:`ABORT_REASONS`; ``moved`` tells whether the step target was sent.
    """
    s = spec(axis)
    g = guard or StepGuard(channel=s.default_channel)
    run = GuardedStep(link, axis, g, timeout_s)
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
    signed_step = step * s.measured_per_step
    times: list[float] = []
    response: list[float] = []
    restore_mode = False
    hold = holds_neutral(link)
    try:
        with ExitStack() as held:
            if hold:
                # the lock-step simulator: neutral on the stepped channel, answered at every sample, keeps its
                # vehicle time in step with our samples from before the mode change on (the step is then the
                # same from run to run); released (confirmed) before the mode is put back
                session = held.enter_context(OverrideSession(link, [g.channel]))
                run.session = session
                session.neutral()  # held from now: ALT_HOLD is entered at a sample of ours, not at wall time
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
            run.watch_rate()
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
            run.flushed()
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
        if abort.reason == AbortReason.TELEMETRY_RATE:
            restore_mode = False  # the vehicle's own hold keeps it where it is, telemetry or not
        if abort.reason in (AbortReason.EXCURSION, AbortReason.TELEMETRY_RATE) and abort.moved:
            _hold_here(link, axis)
        raise
    finally:
        run.rate_notes(notes)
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
