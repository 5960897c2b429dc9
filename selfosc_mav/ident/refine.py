"""Time-domain output-error refinement of the describing-function estimates (beyond the paper).

The describing function (eqs. 3–5) keeps only the first harmonic of the limit cycle and knows the loop only
through a delay folded into it. Here the model

    α ẍ(t) + k_x ẋ(t) + k_xx |ẋ(t)| ẋ(t) + δ = u(t − τ)                                   (1), (2), (15)

is *simulated*, driven by the relay output that was actually recorded (a zero-order hold on the recorded
command samples: the command decided at sample k acts from t_k until t_{k+1}), shifted by a transport delay
τ, and its response is fitted to the measured one by :func:`scipy.optimize.least_squares` over
(α, k_x, k_xx, δ, τ and the initial state x₀, ẋ₀ of every record). The start values are the
describing-function estimates. Confidence intervals come from the Jacobian at the optimum
(cov = s²·(JᵀJ)⁻¹ with s² the residual variance); they assume white measurement noise, so an unmodelled
effect (e.g. a thruster lag) that leaves coloured residuals makes them optimistic.

Structures: ``linear`` (k_xx fixed at 0, model 1), ``nonlinear`` (k_x fixed at 0, model 2), ``affine``
(both, model 15). Several records (e.g. the paper's two experiments) can be fitted jointly with shared
plant parameters and delay and their own initial states.

Modules: :mod:`~selfosc_mav.ident.segment` (the records), :mod:`~selfosc_mav.ident.forward_model` (the
simulation and its numerics), :mod:`~selfosc_mav.ident.output_error` (the least-squares problem),
:mod:`~selfosc_mav.ident.refined_fit` (the result); here the fits a caller asks for: one structure with or
without the actuator lag (:func:`refine`), or all of them (:func:`refine_structures`).

Units: whatever the record is in; with the command in normalized units, α is command·s²/unit, k_x
command·s/unit, k_xx command·s²/unit², δ command units, τ seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import partial
from typing import Any, Literal

from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.bias import BiasMode, fit_drifting, is_drifting, knotted, poor_and_uncleared
from selfosc_mav.ident.forward_model import simulate_response
from selfosc_mav.ident.output_error import fit_output_error
from selfosc_mav.ident.refined_fit import PARAMETER_NAMES, RefinedFit
from selfosc_mav.ident.segment import PreparedSegment, RecordSegment, oscillation_period, prepare_segment

__all__ = [
    "PARAMETER_NAMES",
    "STRUCTURES",
    "RecordSegment",
    "RefinedFit",
    "refine",
    "refine_structures",
    "simulate_response",
]

STRUCTURES: tuple[Structure, ...] = tuple(Structure)
LagMode = Literal["auto", "on", "off"]

#: Shares of the pure-delay fit's excess delay that the lag fit's starts give to the lag (the rest stays
#: delay). Along a single limit cycle α and T_a trade against each other (α + k·T_a is what the oscillation
#: fixes best), and one start can end in a local minimum: FALCON yaw at 10 Hz with 150 ms latency and a 0.1 s
#: lag ended at T_a 0.25 s, α −58% from the whole excess, and at the truth from half of it (lower residual).
LAG_START_SHARES = (1.0, 0.5, 0.25)
LAG_MODES: tuple[LagMode, ...] = ("auto", "on", "off")
#: ``lag="auto"`` keeps the actuator lag only if the fit with it beats the pure-delay fit by an F statistic
#: (ΔSSR / (SSR_lag / dof)) of at least this (one extra parameter; 25 ≈ a 5 σ improvement) ...
LAG_MIN_F = 25.0
#: ... and the fitted T_a is at least this many standard deviations above 0.
LAG_MIN_SIGMA = 3.0
#: The lag fit is tried only if the pure-delay fit's τ exceeds the given delay by 3 σ and this fraction of
#: the oscillation period (a lag is absorbed there as apparent delay).
LAG_MIN_DELAY_FRACTION = 0.005


#: Budget of residual evaluations (Levenberg–Marquardt iterations, each with its Jacobian) of the constant-δ
#: reference on a drifting record (:func:`selfosc_mav.ident.bias.fit_drifting`). Under the drift the constant
#: fit creeps along its valley for the whole default budget (FALCON yaw, 30 % current: 264 Jacobians, 89 of
#: 111 CPU s of the record's analysis, profiled) for an SSR that stays several times the varying bias's; a
#: truncated reference can only have a higher SSR than its optimum, which the evidence rule states.
REFERENCE_EVALUATIONS = 30


def refine(
    segments: RecordSegment | Sequence[RecordSegment],
    *,
    structure: Structure | str,
    alpha: float,
    k_lin: float,
    k_quad: float,
    delta: float = 0.0,
    delay_s: float = 0.0,
    fit_delay: bool = True,
    max_delay_s: float | None = None,
    step_fraction: float = 1.0 / 50.0,
    max_evaluations: int = 400,
    staged: bool = True,
    lag: LagMode = "auto",
    lag_s: float = 0.0,
    known_delay_s: float | None = None,
    bias: BiasMode = "auto",
) -> RefinedFit:
    """Fit α, the drag, δ, τ (and T_a) and the initial state(s) to recorded relay data by output-error least squares.

    Parameters
    ----------
    segments : RecordSegment or sequence of RecordSegment
        One or more records of the same axis; plant parameters and τ are shared, initial states are not.
    structure : Structure or {"linear", "nonlinear", "affine"}
        Which drag terms are free (model (1): k_x; model (2): k_xx; model (15): both).
    alpha, k_lin, k_quad, delta : float
        Start values, normally the describing-function estimates (eqs. 3–6). For a single-drag structure
        only the relevant drag start value is used.
    delay_s : float
        Start value (or fixed value with ``fit_delay=False``) of τ [s], ≥ 0.
    fit_delay : bool
        Fit τ (default) or keep it at ``delay_s``.
    max_delay_s : float, optional
        Largest start value of τ; default a quarter of the oscillation period (τ itself is not bounded,
        see :func:`fit_output_error`).
    step_fraction : float
        RK4 step bound as a fraction of the oscillation period (accuracy vs speed).
    max_evaluations : int
        Budget of residual evaluations for the optimizer.
    staged : bool
        For the affine structure: first fit the linear and nonlinear structures and start from the better
        one (robust against local minima; three fits instead of one).
    lag : {"auto", "on", "off"}
        First-order actuator lag T_a ḟ = u(t − τ) − f between the delayed command and the plant (a thruster's
        spin-up; for a two-level relay any static thruster map is affine in u, so the lag is exact for it).
        ``"off"``: pure delay, the model of eqs. (1), (2), (15). ``"on"``: T_a and τ both fitted.
        ``"auto"`` (default): both fits, and the lag is kept only if it lowers the sum of squared residuals
        by an F statistic ΔSSR/(SSR_lag/dof) ≥ :data:`LAG_MIN_F` and T_a ≥ :data:`LAG_MIN_SIGMA` σ; else the
        pure-delay fit is returned (with ``lag_s`` 0). A lag and a delay have the same phase to first order,
        so without the lag a thruster lag is absorbed into τ and biases α and the drag.
    lag_s : float
        Start value of T_a [s] (``"on"``/``"auto"``); 0 lets the fit start from the pure-delay fit's τ.
    known_delay_s : float, optional
        With ``"auto"``, the delay known to be in the loop (default ``delay_s``): the lag fit is tried only if
        the pure-delay fit's τ exceeds it, and starts from τ = this and T_a = the excess.
    bias : {"auto", "off", "on"}
        A slowly varying δ(t) (:mod:`selfosc_mav.ident.bias`): ``"auto"`` tries it only on a record whose
        per-cycle δ drifts and keeps it only by evidence (a stationary record gets the constant-δ fit
        unchanged); ``"off"``: constant δ; ``"on"``: tried without the drift gate.

    Returns
    -------
    RefinedFit

    Raises
    ------
    IdentificationError
        If a record is malformed or too short, or the start values are unusable (α ≤ 0 or a needed drag ≤ 0).
    """
    segs = [segments] if isinstance(segments, RecordSegment) else list(segments)
    if not segs:
        raise ConfigError("refine needs at least one record")
    if structure not in STRUCTURES:
        raise ConfigError(f"structure must be one of {STRUCTURES}, got {structure!r}")
    structure = Structure(structure)
    if not (math.isfinite(alpha) and alpha > 0.0):
        raise IdentificationError(f"start value alpha must be > 0, got {alpha!r}")
    if not math.isfinite(delay_s):
        raise ConfigError(f"delay_s must be finite, got {delay_s!r}")
    if lag not in LAG_MODES:
        raise ConfigError(f"lag must be one of {LAG_MODES}, got {lag!r}")
    if not (math.isfinite(lag_s) and lag_s >= 0.0):
        raise ConfigError(f"lag_s must be finite and >= 0, got {lag_s!r}")
    prepared = [prepare_segment(s) for s in segs]
    if not 0.0 < step_fraction <= 0.1:
        raise ConfigError(f"step_fraction must be in (0, 0.1], got {step_fraction!r}")
    period = oscillation_period(prepared)
    h_max = max(period * step_fraction, 1e-4)
    tau_max = max_delay_s if max_delay_s is not None else 0.25 * period

    k_lin0 = max(k_lin, 0.0) if math.isfinite(k_lin) else 0.0
    k_quad0 = max(k_quad, 0.0) if math.isfinite(k_quad) else 0.0
    if structure == Structure.LINEAR and k_lin0 <= 0.0:
        raise IdentificationError(f"start value k_lin must be > 0 for the linear structure, got {k_lin!r}")
    if structure == Structure.NONLINEAR and k_quad0 <= 0.0:
        raise IdentificationError(f"start value k_quad must be > 0 for the nonlinear structure, got {k_quad!r}")
    if structure == Structure.AFFINE and k_lin0 <= 0.0 and k_quad0 <= 0.0:
        raise IdentificationError("start values k_lin and k_quad are both <= 0 for the affine structure")
    start = {"alpha": alpha, "k_lin": k_lin0, "k_quad": k_quad0, "delta": delta, "delay_s": delay_s,
             "lag_s": lag_s}  # fmt: skip
    common = (fit_delay, tau_max, period, h_max, max_evaluations, lag,
              delay_s if known_delay_s is None else known_delay_s)  # fmt: skip
    drifting = is_drifting(prepared, bias)
    if structure == Structure.AFFINE and staged:
        # Start the affine fit where the better single-drag fit ended: the describing-function values each
        # explain the whole drag, and a start between them can end in a local minimum.
        singles = []
        for single in (Structure.LINEAR, Structure.NONLINEAR):
            if (k_lin0 if single == Structure.LINEAR else k_quad0) <= 0.0:
                continue
            try:
                # on a drifting record the singles carry δ(t) too (their constant-δ fits would chase the drift)
                singles.append(_fit_lag_mode(knotted(prepared) if drifting else prepared, single, start, *common))
            except IdentificationError:
                continue
        if singles:
            best = min(singles, key=lambda f: f.rms_residual)
            start = {n: best.value(n) for n in PARAMETER_NAMES}
            if not fit_delay:
                start["delay_s"] = delay_s
    if drifting:
        # issue 13: δ(t) first, the lag and delay decided with it; the constant δ as the evidence's reference
        # (ident.bias.fit_drifting: under a constant δ the drift reads as delay and the lag search is wasted)
        reference = partial(fit_output_error, prepared, structure, {**start, "lag_s": 0.0}, fit_delay, tau_max,
                            period, h_max, min(max_evaluations, REFERENCE_EVALUATIONS), max_restarts=1)  # fmt: skip
        return fit_drifting(prepared, lambda records: _fit_lag_mode(records, structure, start, *common), reference,
                            lambda: _fit_lag_mode(prepared, structure, start, *common))  # fmt: skip
    constant = _fit_lag_mode(prepared, structure, start, *common)
    if poor_and_uncleared(constant, prepared, bias):
        # a record too short for the drift test to clear, a constant-δ fit that leaves a slow residual beyond the
        # noise: δ(t) against it by evidence (ident.bias.poor_and_uncleared)
        return fit_drifting(prepared, lambda records: _fit_lag_mode(records, structure, start, *common),
                            lambda: constant, lambda: constant)  # fmt: skip
    return constant


def _fit_lag_mode(
    prepared: list[PreparedSegment], structure: Structure, start: dict[str, float], fit_delay: bool, tau_max: float,
    period: float, h_max: float, max_evaluations: int, lag: LagMode, given_delay_s: float,
) -> RefinedFit:  # fmt: skip
    """:func:`fit_output_error` without, with, or (``"auto"``) without and with the actuator lag (by residual)."""
    args = (tau_max, period, h_max, max_evaluations)
    lag0 = start.get("lag_s", 0.0)
    if lag == "off":
        return fit_output_error(prepared, structure, {**start, "lag_s": 0.0}, fit_delay, *args)
    if lag == "on":
        guess = lag0 if lag0 > 0.0 else 0.02 * period
        return fit_output_error(prepared, structure, {**start, "lag_s": guess}, fit_delay, *args, fit_lag=True)
    # auto: the pure-delay fit starts from the delay that a started lag stands for (same phase, first order)
    plain_start = {**start, "lag_s": 0.0}
    if fit_delay:
        plain_start["delay_s"] = start["delay_s"] + lag0
    plain = fit_output_error(prepared, structure, plain_start, fit_delay, *args)
    # A lag shows up in the pure-delay fit as extra delay (same phase to first order): without a significant
    # one beyond the given delay there is no lag to find, and the second fit is skipped.
    excess = plain.delay_s - given_delay_s if fit_delay else math.inf
    if lag0 <= 0.0 and excess <= max(LAG_MIN_SIGMA * plain.std.delay_s, LAG_MIN_DELAY_FRACTION * period):
        return plain.model_copy(update={"lag_choice": "auto: delay"})
    plain_values = {n: plain.value(n) for n in PARAMETER_NAMES}
    if lag0 > 0.0:
        lag_starts = [dict(start)]
    elif not fit_delay:
        lag_starts = [{**plain_values, "delay_s": start["delay_s"], "lag_s": 0.02 * period}]
    else:  # start from the pure-delay fit, its delay beyond the given one read as lag and delay in shares
        lags = [max(share * (plain.delay_s - given_delay_s), 0.02 * period) for share in LAG_START_SHARES]
        lag_starts = [
            {**plain_values, "lag_s": lag, "delay_s": max(plain.delay_s - lag, given_delay_s)} for lag in lags
        ]
    fits: list[RefinedFit] = []
    for lag_start in lag_starts:
        try:
            fits.append(
                fit_output_error(prepared, structure, lag_start, fit_delay, *args, max_restarts=1, fit_lag=True)
            )
        except IdentificationError:
            continue
    if not fits:
        return plain.model_copy(update={"lag_choice": "auto: delay"})
    lagged = min(fits, key=lambda f: f.rms_residual)
    lagged = lagged.model_copy(update={"evaluations": sum(f.evaluations for f in fits)})
    n_params = len(lagged.covariance) if lagged.covariance is not None else 0
    dof = max(lagged.samples - n_params, 1)
    ssr_plain = plain.rms_residual**2 * plain.samples
    ssr_lag = lagged.rms_residual**2 * lagged.samples
    f_stat = (ssr_plain - ssr_lag) / max(ssr_lag / dof, 1e-300)
    total = plain.evaluations + lagged.evaluations
    if f_stat >= LAG_MIN_F and lagged.lag_s >= LAG_MIN_SIGMA * lagged.std.lag_s:
        return lagged.model_copy(update={"lag_choice": "auto: lag", "evaluations": total})
    return plain.model_copy(update={"lag_choice": "auto: delay", "evaluations": total})


def refine_structures(
    segments: RecordSegment | Sequence[RecordSegment],
    *,
    alpha: float,
    k_lin: float,
    k_quad: float,
    delta: float = 0.0,
    delay_s: float = 0.0,
    fit_delay: bool = True,
    structures: Sequence[Structure | str] = STRUCTURES,
    **kwargs: Any,
) -> dict[Structure, RefinedFit]:
    """:func:`refine` for each structure in ``structures`` from the same start values.

    The affine fit starts from whichever single-drag fit has the smaller residual, so it is never worse than
    the better of the two. Structures whose fit fails are left out.
    """
    fits: dict[Structure, RefinedFit] = {}
    common = dict(fit_delay=fit_delay, **kwargs)
    for s in structures:
        if s == Structure.AFFINE:
            continue
        try:  # refine names a bad structure (ConfigError) before it becomes a key
            fits[Structure(s)] = refine(
                segments, structure=s, alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta, delay_s=delay_s, **common
            )
        except IdentificationError:
            continue
    if Structure.AFFINE in structures:
        singles = list(fits.values())
        try:
            if singles:
                best = min(singles, key=lambda f: f.rms_residual)
                fits[Structure.AFFINE] = refine(
                    segments, structure=Structure.AFFINE, alpha=best.alpha, k_lin=best.k_lin, k_quad=best.k_quad,
                    delta=best.delta, delay_s=best.delay_s if fit_delay else delay_s, staged=False,
                    lag_s=best.lag_s, known_delay_s=delay_s, **common,
                )  # fmt: skip
            else:
                fits[Structure.AFFINE] = refine(
                    segments, structure=Structure.AFFINE, alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta,
                    delay_s=delay_s, **common,
                )  # fmt: skip
        except IdentificationError:
            pass
    return fits
