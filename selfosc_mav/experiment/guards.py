"""The per-sample safety checks of a relay experiment: each one that fails raises ExperimentAbort.

Every sample the experiment reads is checked before it is answered: it must be a number and come after the
previous one in vehicle time (:meth:`SampleGuard.next_sample`); the vehicle must stay in its envelope, keep
sending heartbeats, stay armed and stay in MANUAL (:meth:`SampleGuard.check`). The envelope is the axis's
own: a heading may not leave the setpoint by more than ``Envelope.max_excursion_rad``; a depth must stay
within ``[min_depth_m, max_depth_m]``, with an approach allowed from outside (:class:`DepthEnvelope`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Protocol

from selfosc_mav.axes import Axis, spec
from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import ExperimentAbort
from selfosc_mav.experiment.plan import ExperimentPlan
from selfosc_mav.link.base import MODE_MANUAL, Sample, VehicleLink, heartbeat_loss_s

__all__ = ["APPROACH_MARGIN_M", "DepthEnvelope", "EnvelopeGuard", "ExcursionGuard", "SampleGuard"]

log = logging.getLogger(__name__)

APPROACH_MARGIN_M = 0.5  # how much further out than its start a vehicle approaching the depth envelope may go


class EnvelopeGuard(Protocol):
    """Where one axis may go; built from the plan, fed every sample's measured value (one experiment)."""

    def check(self, value: float, reference: float | None) -> None:
        """Abort (reason ``excursion``) if the measured ``value`` is out of bounds.

        ``reference`` is the setpoint the relay oscillates about, or None while settling (before the relay).
        """


class ExcursionGuard:
    """The measured value may not leave the relay's setpoint by more than ``Envelope.max_excursion_rad``.

    Checked in the relay phase only: while settling there is no setpoint yet.
    """

    def __init__(self, plan: ExperimentPlan) -> None:
        self._spec = spec(plan.axis)
        self._limit = plan.envelope.max_excursion_rad

    def check(self, value: float, reference: float | None) -> None:
        if reference is None:
            return
        s = self._spec
        excursion = abs(s.difference(value, reference))
        if excursion > self._limit:
            raise ExperimentAbort(
                AbortReason.EXCURSION,
                f"{s.quantity} left the setpoint by {s.to_display(excursion):.1f}{s.display_unit}, more than the "
                f"allowed {s.to_display(self._limit):.1f}{s.display_unit}",
            )


class DepthEnvelope:
    """Depth envelope ``[Envelope.min_depth_m, Envelope.max_depth_m]``, down positive [m].

    Inside the envelope all is well; once the relay has brought the vehicle to its setpoint band (|e| ≤ x_a)
    inside the envelope, leaving the envelope aborts. A vehicle outside it before that (at the surface, or
    drifted out while settling at neutral) may approach: with a setpoint depth the relay drives it in, and it
    must not go more than APPROACH_MARGIN_M further out than it had drifted before the relay started. Going
    deeper than the floor of the envelope always aborts.
    """

    def __init__(self, plan: ExperimentPlan) -> None:
        self._spec = spec(plan.axis)
        self._envelope = plan.envelope
        self._setpoint = plan.setpoint  # the plan's (a height, up positive), not the settled one
        self._hysteresis = plan.relay.hysteresis
        self._entered = False
        self._approach_from_m: float | None = None

    def check(self, value: float, reference: float | None) -> None:
        depth = value / self._spec.measured_per_step  # the measured value is the height: depth is down
        relay_phase = reference is not None
        env = self._envelope
        outside = max(env.min_depth_m - depth, depth - env.max_depth_m, 0.0)
        if outside == 0.0:
            if relay_phase and not self._entered:
                setpoint = self._setpoint
                self._entered = (
                    setpoint is None
                    or self._approach_from_m is None
                    or abs(self._spec.error(setpoint, value)) <= self._hysteresis
                )
            return
        where = f"depth {depth:.2f} m is outside the allowed [{env.min_depth_m}, {env.max_depth_m}] m"
        if self._entered or depth > env.max_depth_m + APPROACH_MARGIN_M:
            raise ExperimentAbort(AbortReason.EXCURSION, where)
        if self._setpoint is None:
            raise ExperimentAbort(
                AbortReason.EXCURSION, f"{where}; bring the vehicle inside or give a setpoint depth to approach"
            )
        if not relay_phase or self._approach_from_m is None:
            if self._approach_from_m is None:
                log.info(
                    "%s: the relay will approach the setpoint depth %.2f m",
                    where,
                    self._setpoint / self._spec.measured_per_step,
                )
            self._approach_from_m = max(self._approach_from_m or 0.0, outside)
        elif outside > self._approach_from_m + APPROACH_MARGIN_M:
            raise ExperimentAbort(AbortReason.EXCURSION, f"{where} and moving away from it while approaching")


#: The envelope each axis is kept in (a new axis adds its guard here).
ENVELOPE_GUARDS: dict[Axis, Callable[[ExperimentPlan], EnvelopeGuard]] = {
    Axis.YAW: ExcursionGuard,
    Axis.HEAVE: DepthEnvelope,
}


class SampleGuard:
    """Reads the experiment's samples and checks each one against the plan and the vehicle's status."""

    def __init__(self, link: VehicleLink, plan: ExperimentPlan) -> None:
        self._link = link
        self._plan = plan
        self._envelope = ENVELOPE_GUARDS[spec(plan.axis).axis](plan)
        self._last_time_s: float | None = None

    def next_sample(self) -> Sample:
        """The next sample; a non-finite one or vehicle time going back (a reboot) aborts: neither can be
        answered sensibly, and neither may enter the record."""
        plan = self._plan
        sample = self._link.next_sample(plan.axis, timeout_s=plan.link_timeout_s)
        if not all(math.isfinite(x) for x in (sample.time_s, sample.value, sample.rate)):
            raise ExperimentAbort(
                AbortReason.BAD_SAMPLE,
                f"the vehicle sent a {spec(plan.axis).measurement_message} sample that is not a "
                f"number (t={sample.time_s!r} s, value={sample.value!r}, rate={sample.rate!r})",
            )
        if self._last_time_s is not None and sample.time_s <= self._last_time_s:
            raise ExperimentAbort(
                AbortReason.LINK_LOST,
                f"vehicle time went back from {self._last_time_s:.3f} s "
                f"to {sample.time_s:.3f} s (did the vehicle reboot?)",
            )
        self._last_time_s = sample.time_s
        return sample

    def check(self, sample: Sample, reference: float | None) -> None:
        """Envelope (about ``reference``, the setpoint; None while settling), heartbeat, armed, MANUAL."""
        self._envelope.check(sample.value, reference)
        status = self._link.status()
        if status.heartbeat_age_s > heartbeat_loss_s(self._plan.link_timeout_s):
            raise ExperimentAbort(AbortReason.LINK_LOST, f"no vehicle heartbeat for {status.heartbeat_age_s:.1f} s")
        if not status.armed:
            raise ExperimentAbort(AbortReason.DISARMED, "the vehicle was disarmed during the experiment")
        if status.custom_mode != MODE_MANUAL:
            raise ExperimentAbort(
                AbortReason.MODE_CHANGED,
                f"the vehicle left MANUAL (now mode {status.custom_mode}); the pilot has control",
            )
