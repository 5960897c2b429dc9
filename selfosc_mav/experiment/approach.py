"""A depth experiment starts at its setpoint: the vehicle's own depth hold takes it there first (issue 13).

Without this the relay drives the vehicle from wherever it drifted, saturated all the way (20–40 s of vehicle
time in transit on the hidden vehicles), and the first cycles are no limit cycle. Before the override is taken,
:func:`approach_setpoint` puts the vehicle in ALT_HOLD, sends the setpoint as the depth target
(SET_POSITION_TARGET_GLOBAL_INT in the frame ALT_HOLD takes it in, :mod:`selfosc_mav.link.depth_frame`, as the
verification step does), and waits until the depth is within :data:`APPROACH_TOL_M` of it and slower than
:data:`APPROACH_SPEED_M_S` for :data:`APPROACH_STILL_S`; the experiment then switches to MANUAL and goes on.

Bounded: at most :data:`APPROACH_BASE_S` plus the distance at :data:`APPROACH_MIN_SPEED_M_S` (and never past the
plan's ``max_duration_s``); a vehicle that does not get there in that time starts the relay from where it is,
as before, with a note. Guarded at every sample as the verification step is (:class:`GuardedStep`: the pilot's
mode, disarm or stick, heartbeat, telemetry and its rate, the envelope widened to the start): any of these
raises :class:`~selfosc_mav.errors.ExperimentAbort` with the vehicle left in its hold (a pilot's mode is
theirs). The throttle is held at neutral (no pilot input to ALT_HOLD; the lock-step simulator's clock) and
released before MANUAL; nothing is recorded as relay data (the thrust is the vehicle's own, not ours).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

from selfosc_mav.axes import spec
from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import CommandRejectedError, ExperimentAbort, LinkError
from selfosc_mav.experiment.guards import APPROACH_MARGIN_M
from selfosc_mav.experiment.plan import ExperimentPlan
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_MANUAL, Sample, VehicleLink
from selfosc_mav.link.override import OverrideSession
from selfosc_mav.verify_guard import GuardedStep, StepGuard, VerificationAbort

__all__ = ["APPROACH_TOL_M", "Approach", "approach_setpoint", "safe_band", "start_at_setpoint", "start_in_band"]

log = logging.getLogger(__name__)

#: The approach is done within this distance of the setpoint depth [m] ... : about the relay's own oscillation
#: (Table 4: X_m 0.66 m for FALCON heave), so the relay's transit is less than a cycle. Nearer, ALT_HOLD's slow
#: final approach (an untuned hold converges over many seconds) would cost more time than it saves.
APPROACH_TOL_M = 0.5
#: ... moving slower than this [m/s] (the vehicle then coasts a few centimetres at zero thrust) ...
APPROACH_SPEED_M_S = 0.25
#: ... for this long [s of vehicle time] (not a pass through the band at speed).
APPROACH_STILL_S = 0.2
#: The time bound: this [s] plus the distance at APPROACH_MIN_SPEED_M_S (ArduSub's ALT_HOLD moves its target at
#: most PILOT_SPEED_UP/DN, 0.5 m/s by default in 4.x and 2 m/s in the traces' 4.7 SITL).
APPROACH_BASE_S = 5.0
APPROACH_MIN_SPEED_M_S = 0.25
#: Depth targets are re-sent this often [s of vehicle time] (no ACK exists; a lost one must not stall us).
APPROACH_RESEND_S = 1.0
#: The relay's excursion from its centre as planned before anything is measured: this many hystereses ...
#: (X_m/x_a is 1.19–1.40 in the paper's Tables 2 and 4 and 1.76 in Table 6; the first, transient cycle from
#: rest overshoots less than the limit cycle, as the relay starts half a cycle late) ...
BAND_MARGIN_HYSTERESES = 3.0
#: ... and at least this [m] (a small hysteresis does not make a small oscillation on a slow vehicle).
BAND_MARGIN_MIN_M = 1.0
#: A vehicle this near [m] the safe band (any start inside the bundled envelopes, after the drift of a vehicle
#: left at neutral while the companion connects, or one floating at the surface) is driven to the band's edge by
#: the relay itself: its transit, a few seconds at the relay's thrust (FALCON heave at C = 200 N: about 1 m/s),
#: falls in the first cycle, which is discarded anyway. Farther, the depth hold takes it: an untuned hold took
#: 12-25 s to settle within APPROACH_TOL_M of a target 2-3 m away (FALCON and BlueROV2 in the simulator).
RELAY_TRANSIT_M = 5.0
#: LOCAL_POSITION_NED rate asked for, to know ArduSub's home-vs-origin depth offset [Hz].
APPROACH_FRAME_RATE_HZ = 10.0


@dataclass(frozen=True)
class Approach:
    """What the approach did: from and to [m depth], how long [s of vehicle time], whether it got there."""

    from_depth_m: float
    to_depth_m: float
    duration_s: float
    reached: bool

    def note(self) -> str:
        how = "reached it" if self.reached else "did not get within " f"{APPROACH_TOL_M:g} m in the time allowed"
        return (f"depth hold (ALT_HOLD) took the vehicle from {self.from_depth_m:.2f} m toward the setpoint "
                f"{self.to_depth_m:.2f} m in {self.duration_s:.1f} s of vehicle time and {how}")


def approach_timeout_s(distance_m: float, max_duration_s: float) -> float:
    """The approach's time bound [s]: APPROACH_BASE_S + distance / APPROACH_MIN_SPEED_M_S, at most the plan's."""
    return min(APPROACH_BASE_S + abs(distance_m) / APPROACH_MIN_SPEED_M_S, max_duration_s)


def approach_setpoint(link: VehicleLink, plan: ExperimentPlan, notes: list[str],
                      then: str = "the relay starts from there",
                      within: tuple[float, float] | None = None) -> Approach | None:  # fmt: skip
    """Take a heave experiment's vehicle to its setpoint depth in ALT_HOLD (module docstring).

    None when there is nothing to do: a yaw plan, no setpoint depth, or the vehicle already there and still.
    ``then``: what starts from where the vehicle is when it does not get there (for the note). ``within``: depths
    [m] (low, high) where the approach is done once the vehicle is slow, instead of APPROACH_TOL_M about the
    setpoint (the safe band of :func:`start_in_band`: no need to wait for an untuned hold to settle).
    Leaves the vehicle in ALT_HOLD (the caller switches to MANUAL). Raises ExperimentAbort (the reasons of
    the verification step's guards) when the pilot takes over, the link or its rate is lost, or the vehicle
    leaves the envelope.
    """
    s = spec(plan.axis)
    if s.wrapped or plan.setpoint is None:
        return None
    target = -plan.setpoint  # depth, down positive [m]
    env = plan.envelope
    first = _fresh_sample(link, plan, "depth approach")
    start = -first.value
    if abs(start - target) <= APPROACH_TOL_M and abs(first.rate) <= APPROACH_SPEED_M_S:
        return None
    # a vehicle outside the envelope may come in (as the relay's DepthEnvelope allows), not go further out
    guard = StepGuard(channel=plan.channel, min_depth_m=min(env.min_depth_m, start - APPROACH_MARGIN_M),
                      max_depth_m=max(env.max_depth_m, start + APPROACH_MARGIN_M), link_timeout_s=plan.link_timeout_s,
                      telemetry_rate_hz=plan.telemetry_rate_hz, min_rate_fraction=plan.min_rate_fraction,
                      echo_rate_hz=plan.echo_rate_asked_hz)  # as the experiment asked it (re-asked with the rate)
    run = GuardedStep(link, plan.axis, guard, plan.link_timeout_s, what="depth approach")
    timeout = approach_timeout_s(target - start, plan.max_duration_s)
    log.info("depth approach: from %.2f m to the setpoint %.2f m in ALT_HOLD (at most %.0f s)", start, target,
             timeout)
    try:
        try:
            link.set_mode(MODE_ALT_HOLD)
        except CommandRejectedError as exc:
            raise ExperimentAbort(AbortReason.MODE_CHANGED,
                                  f"depth approach: the vehicle refused ALT_HOLD ({exc})") from exc
        try:
            link.request_depth_frame(APPROACH_FRAME_RATE_HZ)
        except LinkError as exc:
            log.warning("LOCAL_POSITION_NED not requested (%s): the depth target stays home-relative", exc)
        # neutral throttle, answered at every sample: "no stick" to ALT_HOLD, and the lock-step simulator's clock
        with OverrideSession(link, [plan.channel]) as session:
            run.session = session
            run.watch_rate()
            link.channel_echoes(plan.channel)  # drop the backlog: what counts is reported from now on
            link.flush_samples(plan.axis)
            run.flushed()
            sample = run.next()
            t0, sent_at = sample.time_s, -float("inf")
            still_since: float | None = None
            while True:
                if sample.time_s - sent_at >= APPROACH_RESEND_S:
                    link.set_depth_target(target)
                    sent_at = sample.time_s
                near = (abs(-sample.value - target) <= APPROACH_TOL_M if within is None
                        else within[0] <= -sample.value <= within[1])
                close = near and abs(sample.rate) <= APPROACH_SPEED_M_S
                still_since = (still_since if still_since is not None else sample.time_s) if close else None
                elapsed = sample.time_s - t0
                if still_since is not None and sample.time_s - still_since >= APPROACH_STILL_S:
                    return _done(notes, Approach(start, target, elapsed, True), then)
                if elapsed >= timeout:
                    return _done(notes, Approach(start, target, elapsed, False), then)
                sample = run.next()
    except VerificationAbort as abort:  # the guards' words, as the experiment's abort (nothing was written)
        raise ExperimentAbort(str(abort.reason), str(abort)) from abort
    finally:
        run.rate_notes(notes, "the depth approach")


def start_at_setpoint(link: VehicleLink, plan: ExperimentPlan, record: RunRecord) -> bool:
    """:func:`approach_setpoint`, then MANUAL again for the relay; the approach's time and note go in ``record``.
    Returns whether an approach was made (False: nothing done). ExperimentAbort as :func:`approach_setpoint`, and
    ``mode_changed`` when the vehicle refuses MANUAL afterwards (it is then holding its depth)."""
    approach = approach_setpoint(link, plan, record.notes)
    if approach is None:
        return False
    record.approach_s = approach.duration_s
    _back_to_manual(link)
    return True


def _fresh_sample(link: VehicleLink, plan: ExperimentPlan, what: str) -> Sample:
    """The first sample after the queued ones (where the vehicle is now); ``link_lost`` named by ``what``."""
    link.flush_samples(plan.axis)
    try:
        return link.next_sample(plan.axis, plan.link_timeout_s)
    except LinkError as exc:
        raise ExperimentAbort(AbortReason.LINK_LOST, f"{what}: telemetry lost ({exc})") from exc


def _back_to_manual(link: VehicleLink) -> None:
    """MANUAL again for the relay after a depth approach; ``mode_changed`` if the vehicle refuses (it then
    holds its depth)."""
    try:
        link.set_mode(MODE_MANUAL)
    except CommandRejectedError as exc:
        raise ExperimentAbort(AbortReason.MODE_CHANGED,
                              f"the vehicle refused MANUAL after the depth approach (it holds its depth): {exc}"
                              ) from exc


def safe_band(plan: ExperimentPlan) -> tuple[float, float, float]:
    """The depths [m, down positive] a heave relay may oscillate about, and the margin [m] that made them.

    The envelope less the expected excursion on either side: max(BAND_MARGIN_MIN_M, BAND_MARGIN_HYSTERESES · x_a).
    An envelope narrower than two margins gives its middle (the relay's own envelope guard still aborts a
    cycle that leaves the envelope).
    """
    env = plan.envelope
    margin = max(BAND_MARGIN_MIN_M, BAND_MARGIN_HYSTERESES * plan.relay.hysteresis)
    low, high = env.min_depth_m + margin, env.max_depth_m - margin
    if low > high:
        low = high = 0.5 * (env.min_depth_m + env.max_depth_m)
    return low, high, margin


def start_in_band(link: VehicleLink, plan: ExperimentPlan, record: RunRecord) -> float | None:
    """Where a heave relay oscillates under ``depth_start = "band"`` (issue 13), with the reason in ``record``.

    The vehicle inside the safe band (:func:`safe_band`): nothing moves it, the relay oscillates about the depth
    it settles at (returns None, the settle phase's rule). Outside it: the depth hold takes it in
    (:func:`approach_setpoint`, to APPROACH_TOL_M inside the nearer edge, so that "reached" ends in the band), then
    MANUAL; returns None when it got there, else that target's height [m, up positive] for the relay to drive
    to. The profile's setpoint depth is not approached: a start 25 m from it cannot transit within the
    experiment's time at ArduSub's pilot speeds (0.5 m/s by default), and the plant does not depend on depth.
    ExperimentAbort as :func:`start_at_setpoint`.
    """
    first = _fresh_sample(link, plan, "depth start")
    start = -first.value
    low, high, margin = safe_band(plan)
    band = (f"the safe band [{low:.2f}, {high:.2f}] m (the envelope [{plan.envelope.min_depth_m:g}, "
            f"{plan.envelope.max_depth_m:g}] m less {margin:.2f} m of expected excursion)")
    if low <= start <= high:
        text = f"the relay oscillates about the depth the vehicle is at ({start:.2f} m), inside {band}"
        log.info("%s", text)
        record.notes.append(text)
        return None
    middle = 0.5 * (low + high)
    target = min(max(start, min(low + APPROACH_TOL_M, middle)), max(high - APPROACH_TOL_M, middle))
    edge = min(max(start, low), high)  # the relay goes where it is sent: no tolerance needed
    if abs(edge - start) <= RELAY_TRANSIT_M:
        text = (f"the vehicle was at {start:.2f} m, outside {band}: the relay drives it to {edge:.2f} m and "
                "oscillates there (sooner than the depth hold would settle)")
        log.info("%s", text)
        record.notes.append(text)
        return -edge
    record.notes.append(f"the vehicle was at {start:.2f} m, outside {band}: the depth hold takes it to "
                        f"{target:.2f} m")
    approach = approach_setpoint(link, replace(plan, setpoint=-target), record.notes,
                                 then="the relay drives it the rest of the way", within=(low, high))
    if approach is None:  # it came within the tolerance and was still by the time we looked again
        return None
    record.approach_s = approach.duration_s
    _back_to_manual(link)
    return None if approach.reached else -target


def _done(notes: list[str], approach: Approach, then: str) -> Approach:
    text = approach.note()
    (log.info if approach.reached else log.warning)("%s", text)
    notes.append(text if approach.reached else f"{text}: {then}")
    return approach
