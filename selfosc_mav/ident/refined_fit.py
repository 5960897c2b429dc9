"""The output-error refinement's result: fitted parameters with their uncertainty (:mod:`selfosc_mav.ident.refine`)."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, computed_field

from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError

__all__ = ["PARAMETER_NAMES", "Z95", "FitStd", "RefinedFit"]

PARAMETER_NAMES = ("alpha", "k_lin", "k_quad", "delta", "delay_s", "lag_s")

#: Two-sided 95 % quantile of the normal distribution.
Z95 = 1.959963984540054


class FitStd(BaseModel):
    """Standard deviation of each fitted parameter of :data:`PARAMETER_NAMES` (0 for one held fixed).

    Units as the parameters: α, k_lin, k_quad, δ in command units per unit of x (and its derivatives), τ and
    T_a in s.
    """

    model_config = ConfigDict(frozen=True)

    alpha: float
    k_lin: float
    k_quad: float
    delta: float
    delay_s: float
    lag_s: float

    def of(self, name: str) -> float:
        """The standard deviation of parameter ``name`` (one of :data:`PARAMETER_NAMES`)."""
        if name not in PARAMETER_NAMES:
            raise ConfigError(f"unknown parameter {name!r}; known: {PARAMETER_NAMES}")
        return float(getattr(self, name))


class RefinedFit(BaseModel):
    """Result of the output-error fit.

    JSON: structure, the values of :data:`PARAMETER_NAMES`, ``std``, ``ci95`` (each parameter's 95 %
    interval), the residuals, ``samples``, ``success``, ``fitted_delay``, ``fitted_lag``, ``lag_choice`` and
    ``varying_bias``.

    Attributes
    ----------
    structure : Structure
    alpha, k_lin, k_quad, delta : float
        Fitted model parameters (the fixed drag term of a single-drag structure is exactly 0).
    delay_s : float
        Fitted transport delay τ [s] between the recorded command and the measured response.
    lag_s : float
        Fitted time constant T_a [s] of the first-order actuator lag T_a ḟ = u(t − τ) − f between the delayed
        command and the plant (0 when the lag is not fitted or was rejected, see ``lag_choice``).
    fitted_lag : bool
        Whether T_a was fitted (and kept) in this result.
    varying_bias : bool
        Whether δ varied in time in this fit (:mod:`selfosc_mav.ident.bias`: a current that drifted during the
        record, kept by evidence); ``delta`` is then its mean over the record (a joint fit: over the first
        record with a varying bias; the others have their own mean).
    lag_choice : str
        How the lag was decided: ``"off"`` (not tried), ``"on"`` (always fitted), ``"auto: lag"`` /
        ``"auto: delay"`` (the rule of :data:`LAG_MIN_F` and :data:`LAG_MIN_SIGMA` kept / rejected it).
    std : FitStd
        Standard deviation of each fitted parameter (0 for fixed ones).
    rms_residual : float
        Root-mean-square of the measured − simulated position (units of x).
    relative_residual : float
        ``rms_residual`` divided by the RMS of the measured position about its mean.
    samples : int
        Number of samples fitted.
    initial_states : tuple of (float, float)
        Fitted (x₀, ẋ₀) of each record.
    success : bool
        Whether the optimizer reported convergence.
    message : str
        The optimizer's message.
    evaluations : int
        Number of model simulations used.
    fitted_delay : bool
        Whether τ was fitted (else held at the given value).
    covariance : tuple of tuple of float, optional
        Covariance of the fitted (internal) parameters, physical units (not in the JSON).
    """

    model_config = ConfigDict(frozen=True, serialize_by_alias=True)

    structure: Structure
    alpha: float
    k_lin: float
    k_quad: float
    delta: float
    delay_s: float
    std: FitStd
    rms_residual: float
    relative_residual: float
    samples: int
    initial_states: tuple[tuple[float, float], ...] = Field(exclude=True)
    success: bool
    message: str = Field(exclude=True)
    evaluations: int = Field(exclude=True)
    fitted_delay: bool = True
    lag_s: float = 0.0
    fitted_lag: bool = False
    lag_choice: str = "off"
    varying_bias: bool = False
    covariance: tuple[tuple[float, ...], ...] | None = Field(default=None, exclude=True, repr=False)

    def value(self, name: str) -> float:
        """The fitted value of parameter ``name`` (one of :data:`PARAMETER_NAMES`)."""
        if name not in PARAMETER_NAMES:
            raise ConfigError(f"unknown parameter {name!r}; known: {PARAMETER_NAMES}")
        return float(getattr(self, name))

    def ci95(self, name: str) -> tuple[float, float]:
        """95 % confidence interval (value ± 1.96·std) of parameter ``name``."""
        v, s = self.value(name), self.std.of(name)
        return v - Z95 * s, v + Z95 * s

    def relative_std(self, name: str) -> float:
        """std/|value| of parameter ``name`` (inf for a zero value)."""
        v = abs(self.value(name))
        return self.std.of(name) / v if v > 0.0 else math.inf

    @property
    def drag_relative_std(self) -> float:
        """Relative std of the drag term(s) the structure fits (the larger one for the affine model)."""
        if self.structure == Structure.LINEAR:
            return self.relative_std("k_lin")
        if self.structure == Structure.NONLINEAR:
            return self.relative_std("k_quad")
        return max(self.relative_std("k_lin"), self.relative_std("k_quad"))

    @computed_field(alias="ci95")  # type: ignore[prop-decorator]
    @property
    def ci95_by_name(self) -> dict[str, tuple[float, float]]:
        """:meth:`ci95` of every parameter of :data:`PARAMETER_NAMES` (``ci95`` in the JSON)."""
        return {name: self.ci95(name) for name in PARAMETER_NAMES}
