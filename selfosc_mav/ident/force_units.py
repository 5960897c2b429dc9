"""An analysed relay experiment seen through a thruster map: its estimates and fits in the map's force units.

A record's command takes two values, the relay levels u_lo and u_hi; through a static map f they are two
forces, f = m + K·u exactly at those two values (:meth:`ThrusterMap.two_level
<selfosc_mav.ident.actuator.ThrusterMap.two_level>`). A fit in command units, α̃ ẍ + k̃_x ẋ + k̃_xx|ẋ|ẋ + δ̃ = u,
is therefore the force-unit plant

    α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = f(u),   α = K α̃,  k_x = K k̃_x,  k_xx = K k̃_xx,  δ = K δ̃ + m,

and the record's segment, its command passed through the map, drives the output-error forward model in those
units (the refinement's model unchanged: the map is applied to the recorded command values before it). All
experiments then describe one plant whatever their relay amplitudes, so the paper's two-experiment rule, the
joint refinement and the fit choice work on it as they do on a linear actuator. Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from selfosc_mav.enums import DelaySource
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.estimators import Estimates
from selfosc_mav.ident.fit_choice import FitRecord
from selfosc_mav.ident.limit_cycle import LimitCycle
from selfosc_mav.ident.refine import RecordSegment, RefinedFit

__all__ = ["ForceUnitRecord", "MappedRecord", "estimates_in_force_units", "fit_in_force_units", "mapped_segment"]


class MappedRecord(FitRecord, Protocol):
    """What is read of an analysed experiment (:class:`selfosc_mav.analysis.AnalyzedExperiment`): what the fit
    choice reads, and the limit cycle, estimates, delays and relay levels."""

    @property
    def cycle(self) -> LimitCycle: ...
    @property
    def estimates(self) -> Estimates: ...
    @property
    def delay_transport_s(self) -> float: ...
    @property
    def delay_source(self) -> DelaySource: ...
    @property
    def hysteresis(self) -> float: ...
    @property
    def relay_levels(self) -> tuple[float, float]: ...


def fit_in_force_units(fit: RefinedFit, gain: float, offset: float) -> RefinedFit:
    """A command-unit refined fit in force units (module docstring); residuals are in x and stay as they are."""
    std = fit.std.model_copy(update={n: gain * fit.std.of(n) for n in ("alpha", "k_lin", "k_quad", "delta")})
    return fit.model_copy(update={
        "alpha": gain * fit.alpha, "k_lin": gain * fit.k_lin, "k_quad": gain * fit.k_quad,
        "delta": gain * fit.delta + offset, "std": std, "covariance": None,
    })  # fmt: skip


def estimates_in_force_units(est: Estimates, gain: float, offset: float) -> Estimates:
    """Describing-function estimates in force units (module docstring)."""
    return replace(est, alpha=gain * est.alpha, k_lin=gain * est.k_lin, k_quad=gain * est.k_quad,
                   delta=gain * est.delta + offset, alpha_std=gain * est.alpha_std, k_lin_std=gain * est.k_lin_std,
                   k_quad_std=gain * est.k_quad_std, delta_std=gain * est.delta_std)


def mapped_segment(segment: RecordSegment, thrusters: ThrusterMap) -> RecordSegment:
    """The segment with every recorded command value passed through the static map (f in place of u)."""
    command = [thrusters.force(float(u)) if math.isfinite(float(u)) else float(u)
               for u in np.asarray(segment.command, dtype=float)]
    return RecordSegment(time_s=segment.time_s, position=segment.position, command=command,
                         fit_start=segment.fit_start)


@dataclass
class ForceUnitRecord:
    """``base`` with its estimates, fits and segment in the force units of ``thrusters`` (module docstring)."""

    base: MappedRecord
    thrusters: ThrusterMap
    _refined: dict[str, RefinedFit] = field(init=False)
    _estimates: Estimates = field(init=False)
    _gain: float = field(init=False)
    _offset: float = field(init=False)

    def __post_init__(self) -> None:
        low, high = self.base.relay_levels
        self._gain, self._offset = self.thrusters.two_level(low, high)
        if not self._gain > 0.0:
            raise ValueError(f"the thruster map gives no force difference between the relay levels {low:.3g} and "
                             f"{high:.3g}")
        self._estimates = estimates_in_force_units(self.base.estimates, self._gain, self._offset)
        self._refined = {n: fit_in_force_units(f, self._gain, self._offset) for n, f in self.base.refined.items()}

    @property
    def gain(self) -> float:
        """K: force per unit command between the relay levels."""
        return self._gain

    @property
    def cycle(self) -> LimitCycle:
        return self.base.cycle

    @property
    def estimates(self) -> Estimates:
        return self._estimates

    @property
    def refined(self) -> Mapping[str, RefinedFit]:
        return self._refined

    @property
    def delay_s(self) -> float:
        return self.base.delay_s

    @property
    def delay_sampling_s(self) -> float:
        return self.base.delay_sampling_s

    @property
    def delay_transport_s(self) -> float:
        return self.base.delay_transport_s

    @property
    def delay_source(self) -> DelaySource:
        return self.base.delay_source

    @property
    def hysteresis(self) -> float:
        return self.base.hysteresis

    @property
    def relay_amplitude(self) -> float:
        return self.base.relay_amplitude

    @property
    def relay_levels(self) -> tuple[float, float]:
        return self.base.relay_levels

    def segment(self) -> RecordSegment:
        return mapped_segment(self.base.segment(), self.thrusters)
