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

Numerics: the input is piecewise constant with breakpoints only where the recorded command changed (the
relay switches), moved by τ. Between breakpoints the state is integrated with classic RK4 in fixed steps of
at most ``step_fraction`` of the oscillation period, and the position at the sample times is obtained by
cubic Hermite interpolation of (x, ẋ) at the integration nodes (vectorized), so a fit costs a few hundred
thousand floating-point operations per simulation whatever the sample rate.

Units: whatever the record is in; with the command in normalized units, α is command·s²/unit, k_x
command·s/unit, k_xx command·s²/unit², δ command units, τ seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, computed_field
from scipy.optimize import least_squares

from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.plant import PlantModel

__all__ = [
    "PARAMETER_NAMES",
    "STRUCTURES",
    "RecordSegment",
    "RefinedFit",
    "refine",
    "refine_structures",
    "simulate_response",
]

FloatArray = NDArray[np.float64]
STRUCTURES: tuple[Structure, ...] = tuple(Structure)
PARAMETER_NAMES = ("alpha", "k_lin", "k_quad", "delta", "delay_s", "lag_s")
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

#: Two-sided 95 % quantile of the normal distribution.
Z95 = 1.959963984540054


@dataclass(frozen=True)
class RecordSegment:
    """One recorded relay experiment prepared for the fit.

    Parameters
    ----------
    time_s : array_like
        Vehicle time of each sample [s], strictly increasing (irregular is fine).
    position : array_like
        Measured x at each sample (e.g. −error = value − setpoint, so heading wrap-around is gone).
    command : array_like
        Command sent at each sample, acting from that sample until the next one (zero-order hold).
    fit_start : int
        Index of the first sample fitted; earlier samples only supply the input history (the command
        in effect before a delayed switch).
    """

    time_s: ArrayLike
    position: ArrayLike
    command: ArrayLike
    fit_start: int = 0


@dataclass(frozen=True)
class _Prepared:
    t: FloatArray  # fitted sample times
    y: FloatArray  # fitted positions
    change_t: FloatArray  # times at which the command changed (before the delay)
    change_u: FloatArray  # command from each change on
    u_before: float  # command in effect before the first change
    x0: float
    v0: float


class RefinedFit(BaseModel):
    """Result of the output-error fit.

    JSON: structure, the values of :data:`PARAMETER_NAMES`, ``std``, ``ci95`` (each parameter's 95 %
    interval), the residuals, ``samples``, ``success``, ``fitted_delay``, ``fitted_lag`` and ``lag_choice``.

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
    lag_choice : str
        How the lag was decided: ``"off"`` (not tried), ``"on"`` (always fitted), ``"auto: lag"`` /
        ``"auto: delay"`` (the rule of :data:`LAG_MIN_F` and :data:`LAG_MIN_SIGMA` kept / rejected it).
    std : dict
        Standard deviation of each fitted parameter (keys of :data:`PARAMETER_NAMES`; 0 for fixed ones).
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
    std: dict[str, float]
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
    covariance: tuple[tuple[float, ...], ...] | None = Field(default=None, exclude=True, repr=False)

    def value(self, name: str) -> float:
        """The fitted value of parameter ``name`` (one of :data:`PARAMETER_NAMES`)."""
        if name not in PARAMETER_NAMES:
            raise ConfigError(f"unknown parameter {name!r}; known: {PARAMETER_NAMES}")
        return float(getattr(self, name))

    def ci95(self, name: str) -> tuple[float, float]:
        """95 % confidence interval (value ± 1.96·std) of parameter ``name``."""
        v, s = self.value(name), self.std[name]
        return v - Z95 * s, v + Z95 * s

    def relative_std(self, name: str) -> float:
        """std/|value| of parameter ``name`` (inf for a zero value)."""
        v = abs(self.value(name))
        return self.std[name] / v if v > 0.0 else math.inf

    @property
    def drag_relative_std(self) -> float:
        """Relative std of the drag term(s) the structure fits (the larger one for the affine model)."""
        if self.structure == "linear":
            return self.relative_std("k_lin")
        if self.structure == "nonlinear":
            return self.relative_std("k_quad")
        return max(self.relative_std("k_lin"), self.relative_std("k_quad"))

    @computed_field(alias="ci95")  # type: ignore[prop-decorator]
    @property
    def ci95_by_name(self) -> dict[str, tuple[float, float]]:
        """:meth:`ci95` of every parameter of :data:`PARAMETER_NAMES` (``ci95`` in the JSON)."""
        return {name: self.ci95(name) for name in PARAMETER_NAMES}


def _prepare(segment: RecordSegment) -> _Prepared:
    t_all = np.asarray(segment.time_s, dtype=float)
    y_all = np.asarray(segment.position, dtype=float)
    u_all = np.asarray(segment.command, dtype=float)
    if t_all.ndim != 1 or y_all.shape != t_all.shape or u_all.shape != t_all.shape:
        raise IdentificationError(
            f"time_s, position and command must be 1-D of equal length, got {t_all.shape}, {y_all.shape}, "
            f"{u_all.shape}"
        )
    i0 = int(segment.fit_start)
    if not 0 <= i0 < t_all.size:
        raise IdentificationError(f"fit_start {i0} is outside the record of {t_all.size} samples")
    if t_all.size - i0 < 20:
        raise IdentificationError(f"only {t_all.size - i0} samples to fit; the refinement needs at least 20")
    if not (np.all(np.isfinite(t_all)) and np.all(np.isfinite(y_all)) and np.all(np.isfinite(u_all))):
        raise IdentificationError("record contains non-finite values (NaN or inf)")
    if np.any(np.diff(t_all) <= 0.0):
        raise IdentificationError("time_s must be strictly increasing (vehicle timestamps)")
    changes = np.flatnonzero(np.diff(u_all) != 0.0) + 1
    t = t_all[i0:]
    y = y_all[i0:]
    # Initial velocity guess: a local line fit over the first few samples.
    n = min(5, t.size)
    v0 = float(np.polyfit(t[:n] - t[0], y[:n], 1)[0]) if n >= 2 else 0.0
    return _Prepared(
        t=t, y=y, change_t=t_all[changes], change_u=u_all[changes], u_before=float(u_all[0]),
        x0=float(y[0]), v0=v0,
    )  # fmt: skip


def _lagged_start(p: _Prepared, shifted: FloatArray, k: int, t_start: float, lag: float) -> float:
    """Lag output f at t_start: the lag run exactly over the (delayed) command history, from rest at u_before.

    ``k`` is the number of delayed command changes at or before t_start.
    """
    f = p.u_before
    ends = [*(float(v) for v in shifted[1:k]), t_start]
    for j in range(k):  # change_u[j] acts from shifted[j] to ends[j]
        u_j = float(p.change_u[j])
        f = u_j + (f - u_j) * math.exp(-(ends[j] - float(shifted[j])) / lag)
    return f


def _simulate_nodes(
    p: _Prepared, alpha: float, k_lin: float, k_quad: float, delta: float, delay: float, x0: float, v0: float,
    h_max: float, lag: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Integration nodes (times, x, ẋ) covering p.t[0]..p.t[-1], with nodes at every delayed breakpoint.

    With ``lag`` T_a > 0 the delayed command passes through T_a ḟ = u(t − τ) − f before the plant; between
    breakpoints u is constant, so f is the exact exponential and enters the RK4 stages as a known forcing.
    """
    t_start, t_end = float(p.t[0]), float(p.t[-1])
    shifted = p.change_t + delay
    # command in effect at t_start: the last change at or before t_start − delay
    k = int(np.searchsorted(shifted, t_start, side="right"))
    u = p.u_before if k == 0 else float(p.change_u[k - 1])
    inside = np.flatnonzero((shifted > t_start) & (shifted < t_end))
    bounds = [t_start, *(float(v) for v in shifted[inside]), t_end]
    forces = [u, *(float(v) for v in p.change_u[inside])]
    f = _lagged_start(p, shifted, k, t_start, lag) if lag > 0.0 else u
    plant = PlantModel(alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta)
    ts = [t_start]
    xs = [x0]
    vs = [v0]
    for j in range(len(forces)):
        a, b = bounds[j], bounds[j + 1]
        span = b - a
        if span <= 0.0:
            continue
        n = max(1, math.ceil(span / h_max))
        h = span / n
        uj = forces[j]
        seg_x, seg_v, f = plant.trajectory(xs[-1], vs[-1], uj, span, n, lag_s=lag, lag_output=f)
        ts += [a + i * h for i in range(1, n)]
        ts.append(b)  # exact breakpoint, no accumulated rounding
        xs += seg_x
        vs += seg_v
    return np.asarray(ts), np.asarray(xs), np.asarray(vs)


def _hermite(nodes_t: FloatArray, nodes_x: FloatArray, nodes_v: FloatArray, t: FloatArray) -> FloatArray:
    """Cubic Hermite interpolation of x (with ẋ) at times t inside the node range."""
    i = np.clip(np.searchsorted(nodes_t, t, side="right") - 1, 0, nodes_t.size - 2)
    t0 = nodes_t[i]
    h = nodes_t[i + 1] - t0
    s = (t - t0) / h
    if nodes_x.ndim == 2:  # columns of a batch
        s = s[:, None]
        h = h[:, None]
    s2 = s * s
    s3 = s2 * s
    return (
        (2.0 * s3 - 3.0 * s2 + 1.0) * nodes_x[i]
        + (s3 - 2.0 * s2 + s) * h * nodes_v[i]
        + (-2.0 * s3 + 3.0 * s2) * nodes_x[i + 1]
        + (s3 - s2) * h * nodes_v[i + 1]
    )


def _period(prepared: Sequence[_Prepared]) -> float:
    """Shortest oscillation period of the records: twice the median interval between command changes."""
    gaps = [float(np.median(np.diff(p.change_t))) for p in prepared if p.change_t.size >= 3]
    return 2.0 * min(gaps) if gaps else float(min(p.t[-1] - p.t[0] for p in prepared))


def simulate_response(
    segment: RecordSegment,
    *,
    alpha: float,
    k_lin: float,
    k_quad: float,
    delta: float,
    delay_s: float,
    x0: float,
    v0: float,
    lag_s: float = 0.0,
    step_fraction: float = 1.0 / 50.0,
) -> FloatArray:
    """Simulated x at the fitted sample times of ``segment`` for given parameters (the fit's forward model).

    Parameters
    ----------
    segment : RecordSegment
        The record (its command drives the model through a zero-order hold, delayed by ``delay_s``).
    alpha, k_lin, k_quad, delta : float
        Model parameters of α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = u(t − τ).
    delay_s : float
        τ [s].
    x0, v0 : float
        State at the first fitted sample.
    lag_s : float
        Actuator lag time constant T_a [s] (≤ 0: none); the lag starts at rest on the command before the record.
    step_fraction : float
        RK4 step bound as a fraction of the oscillation period.
    """
    p = _prepare(segment)
    h = max(_period([p]) * step_fraction, 1e-4)
    nt, nx, nv = _simulate_nodes(p, alpha, k_lin, k_quad, delta, delay_s, x0, v0, h, max(lag_s, 0.0))
    return _hermite(nt, nx, nv, p.t)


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
) -> RefinedFit:
    """Fit α, the drag, δ, τ (and T_a) and the initial state(s) to recorded relay data by output-error least squares.

    Parameters
    ----------
    segments : RecordSegment or sequence of RecordSegment
        One or more records of the same axis; plant parameters and τ are shared, initial states are not.
    structure : {"linear", "nonlinear", "affine"}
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
        see :func:`_fit`).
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
    prepared = [_prepare(s) for s in segs]
    if not 0.0 < step_fraction <= 0.1:
        raise ConfigError(f"step_fraction must be in (0, 0.1], got {step_fraction!r}")
    period = _period(prepared)
    h_max = max(period * step_fraction, 1e-4)
    tau_max = max_delay_s if max_delay_s is not None else 0.25 * period

    k_lin0 = max(k_lin, 0.0) if math.isfinite(k_lin) else 0.0
    k_quad0 = max(k_quad, 0.0) if math.isfinite(k_quad) else 0.0
    if structure == "linear" and k_lin0 <= 0.0:
        raise IdentificationError(f"start value k_lin must be > 0 for the linear structure, got {k_lin!r}")
    if structure == "nonlinear" and k_quad0 <= 0.0:
        raise IdentificationError(f"start value k_quad must be > 0 for the nonlinear structure, got {k_quad!r}")
    if structure == "affine" and k_lin0 <= 0.0 and k_quad0 <= 0.0:
        raise IdentificationError("start values k_lin and k_quad are both <= 0 for the affine structure")
    start = {"alpha": alpha, "k_lin": k_lin0, "k_quad": k_quad0, "delta": delta, "delay_s": delay_s,
             "lag_s": lag_s}
    common = (fit_delay, tau_max, period, h_max, max_evaluations, lag,
              delay_s if known_delay_s is None else known_delay_s)
    if structure == "affine" and staged:
        # Start the affine fit where the better single-drag fit ended: the describing-function values each
        # explain the whole drag, and a start between them can end in a local minimum.
        singles = []
        for single in (Structure.LINEAR, Structure.NONLINEAR):
            if (k_lin0 if single == "linear" else k_quad0) <= 0.0:
                continue
            try:
                singles.append(_fit_lag_mode(prepared, single, start, *common))
            except IdentificationError:
                continue
        if singles:
            best = min(singles, key=lambda f: f.rms_residual)
            start = {n: best.value(n) for n in PARAMETER_NAMES}
            if not fit_delay:
                start["delay_s"] = delay_s
    return _fit_lag_mode(prepared, structure, start, *common)


def _fit_lag_mode(
    prepared: list[_Prepared], structure: Structure, start: dict[str, float], fit_delay: bool, tau_max: float,
    period: float, h_max: float, max_evaluations: int, lag: LagMode, given_delay_s: float,
) -> RefinedFit:
    """:func:`_fit` without, with, or (``"auto"``) without and with the actuator lag, choosing by residual."""
    args = (tau_max, period, h_max, max_evaluations)
    lag0 = start.get("lag_s", 0.0)
    if lag == "off":
        return _fit(prepared, structure, {**start, "lag_s": 0.0}, fit_delay, *args)
    if lag == "on":
        guess = lag0 if lag0 > 0.0 else 0.02 * period
        return _fit(prepared, structure, {**start, "lag_s": guess}, fit_delay, *args, fit_lag=True)
    # auto: the pure-delay fit starts from the delay that a started lag stands for (same phase, first order)
    plain_start = {**start, "lag_s": 0.0}
    if fit_delay:
        plain_start["delay_s"] = start["delay_s"] + lag0
    plain = _fit(prepared, structure, plain_start, fit_delay, *args)
    # A lag shows up in the pure-delay fit as extra delay (same phase to first order): without a significant
    # one beyond the given delay there is no lag to find, and the second fit is skipped.
    excess = plain.delay_s - given_delay_s if fit_delay else math.inf
    if lag0 <= 0.0 and excess <= max(LAG_MIN_SIGMA * plain.std["delay_s"], LAG_MIN_DELAY_FRACTION * period):
        return plain.model_copy(update={"lag_choice": "auto: delay"})
    plain_values = {n: plain.value(n) for n in PARAMETER_NAMES}
    if lag0 > 0.0:
        lag_starts = [dict(start)]
    elif not fit_delay:
        lag_starts = [{**plain_values, "delay_s": start["delay_s"], "lag_s": 0.02 * period}]
    else:  # start from the pure-delay fit, its delay beyond the given one read as lag and delay in shares
        lags = [max(share * (plain.delay_s - given_delay_s), 0.02 * period) for share in LAG_START_SHARES]
        lag_starts = [{**plain_values, "lag_s": lag, "delay_s": max(plain.delay_s - lag, given_delay_s)}
                      for lag in lags]
    fits: list[RefinedFit] = []
    for lag_start in lag_starts:
        try:
            fits.append(_fit(prepared, structure, lag_start, fit_delay, *args, max_restarts=1, fit_lag=True))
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
    if f_stat >= LAG_MIN_F and lagged.lag_s >= LAG_MIN_SIGMA * lagged.std["lag_s"]:
        return lagged.model_copy(update={"lag_choice": "auto: lag", "evaluations": total})
    return plain.model_copy(update={"lag_choice": "auto: delay", "evaluations": total})


def _fit(
    prepared: list[_Prepared], structure: Structure, start: dict[str, float], fit_delay: bool, tau_max: float,
    period: float, h_max: float, max_evaluations: int, max_restarts: int = 3, fit_lag: bool = False,
) -> RefinedFit:
    """The least-squares problem itself (Levenberg–Marquardt, unbounded internal coordinates).

    α (and the single drag of a linear/nonlinear structure) are fitted as logarithms, so they stay > 0
    without bounds; δ, τ and the affine drags are free. No bounds matters: a true τ of 0 (or a true k_x of 0
    in an affine fit) lies inside the search space, so the optimizer converges to it and the Jacobian
    covariance is the usual one; a slightly negative estimate is a statistical result, reported as is.
    The actuator lag T_a (``fit_lag``) is free too; the model uses max(T_a, 0).
    """
    names: list[str] = ["alpha"]
    log_params = {"alpha"}
    theta0: list[float] = [math.log(start["alpha"])]
    scale: list[float] = [1.0]
    amp = max(float(np.max([np.ptp(p.y) for p in prepared])), 1e-9)
    vel = amp / max(period, 1e-6)
    u_amp = max(float(np.max(np.abs(p.change_u))) if p.change_u.size else 1.0 for p in prepared)
    if structure == "linear":
        names.append("k_lin")
        log_params.add("k_lin")
        theta0.append(math.log(start["k_lin"]))
        scale.append(1.0)
    elif structure == "nonlinear":
        names.append("k_quad")
        log_params.add("k_quad")
        theta0.append(math.log(start["k_quad"]))
        scale.append(1.0)
    else:
        drag_scale = max(start["k_lin"], start["k_quad"] * vel, 1e-9)
        names += ["k_lin", "k_quad"]
        theta0 += [start["k_lin"], start["k_quad"]]
        scale += [drag_scale, drag_scale / max(vel, 1e-9)]
    names.append("delta")
    theta0.append(start["delta"])
    scale.append(max(abs(start["delta"]), 1e-3 * u_amp))
    if fit_delay:
        names.append("delay_s")
        theta0.append(min(start["delay_s"], tau_max))
        scale.append(max(0.01 * period, abs(start["delay_s"])))
    if fit_lag:
        names.append("lag_s")
        theta0.append(max(start.get("lag_s", 0.0), 0.0))
        scale.append(max(0.01 * period, abs(start.get("lag_s", 0.0))))
    n_plant = len(names)
    for i, p in enumerate(prepared):
        names += [f"x0[{i}]", f"v0[{i}]"]
        theta0 += [p.x0, p.v0]
        scale += [amp, max(vel, abs(p.v0))]
    index = {n: i for i, n in enumerate(names)}
    tau_col = index.get("delay_s", -1)
    n_samples = sum(p.t.size for p in prepared)
    offsets = np.cumsum([0] + [p.t.size for p in prepared])
    evaluations = 0
    diff_rel = 1e-6
    big = 1e3 * amp  # residual for a simulation that blew up (keeps the optimizer away from there)

    def physical(theta: FloatArray, name: str, default: float = 0.0) -> float:
        if name not in index:
            return default
        v = float(theta[index[name]])
        return math.exp(min(v, 700.0)) if name in log_params else v

    def unpack(theta: FloatArray) -> tuple[float, float, float, float, float, float]:
        return (physical(theta, "alpha"), physical(theta, "k_lin"), physical(theta, "k_quad"),
                physical(theta, "delta"), physical(theta, "delay_s", start["delay_s"]), physical(theta, "lag_s"))

    def simulate(i: int, theta: FloatArray) -> FloatArray:
        p = prepared[i]
        a, kl, kq, d, tau, lag = unpack(theta)
        x0 = float(theta[n_plant + 2 * i])
        v0 = float(theta[n_plant + 2 * i + 1])
        with np.errstate(all="ignore"):
            try:
                nt, nx, nv = _simulate_nodes(p, a, kl, kq, d, tau, x0, v0, h_max, max(lag, 0.0))
            except (OverflowError, ZeroDivisionError):
                return np.full(p.t.size, big)
            out = _hermite(nt, nx, nv, p.t) - p.y
        return np.where(np.isfinite(out), out, big)

    def residuals(theta: FloatArray) -> FloatArray:
        nonlocal evaluations
        evaluations += len(prepared)
        return np.concatenate([simulate(i, theta) for i in range(len(prepared))])

    def jacobian(theta: FloatArray) -> FloatArray:
        """Forward differences, one plain-float simulation per column (the fast path)."""
        nonlocal evaluations
        jac = np.zeros((n_samples, theta.size))
        for i in range(len(prepared)):
            rows = slice(int(offsets[i]), int(offsets[i + 1]))
            base = simulate(i, theta)
            evaluations += 1
            for col in [*range(n_plant), n_plant + 2 * i, n_plant + 2 * i + 1]:
                if col == tau_col:
                    # Central differences on a coarse step: moving the delayed breakpoints moves the whole
                    # integration grid, whose (tiny) interpolation error would swamp a fine forward step.
                    step = 1e-3 * period
                    up = theta.copy()
                    up[col] += step
                    down = theta.copy()
                    down[col] -= step
                    jac[rows, col] = (simulate(i, up) - simulate(i, down)) / (2.0 * step)
                    evaluations += 2
                    continue
                step = diff_rel * max(abs(float(theta[col])), scale[col])
                moved = theta.copy()
                moved[col] += step
                jac[rows, col] = (simulate(i, moved) - base) / step
                evaluations += 1
        return jac

    x0_vec = np.asarray(theta0, dtype=float)
    # The plant parameters and τ lie in a long, curved valley (a slower plant with less delay looks much
    # the same); Levenberg–Marquardt's damping can grow until it creeps along it. Restarting from where it
    # stopped resets the damping, so restart until a restart no longer lowers the cost measurably.
    cost = math.inf
    result = None
    for _restart in range(max_restarts):
        try:
            attempt = least_squares(
                residuals, x0_vec, jac=jacobian, method="lm", x_scale="jac",
                max_nfev=max_evaluations, xtol=1e-10, ftol=1e-10, gtol=1e-10,
            )  # fmt: skip
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise IdentificationError(f"output-error refinement failed: {exc}") from exc
        improved = attempt.cost < cost * (1.0 - 1e-7)
        if result is None or attempt.cost < result.cost:
            result = attempt
        if not improved:
            break
        cost = attempt.cost
        x0_vec = attempt.x
    assert result is not None
    theta = result.x
    res = result.fun
    if not np.all(np.isfinite(res)) or np.any(np.abs(res) >= big):
        raise IdentificationError("output-error refinement diverged (the simulated response blew up)")
    dof = max(n_samples - theta.size, 1)
    s2 = float(res @ res) / dof
    jac = jacobian(theta)
    try:
        cov = np.linalg.pinv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        cov = np.full((theta.size, theta.size), np.nan)
    # internal → physical: d(exp θ) = exp θ · dθ (delta method)
    factor = np.array([physical(theta, n) if n in log_params else 1.0 for n in names])
    cov = cov * np.outer(factor, factor)
    stds_vec = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    a, kl, kq, d, tau, lag = unpack(theta)
    std = {name: (float(stds_vec[index[name]]) if name in index else 0.0) for name in PARAMETER_NAMES}
    rms = math.sqrt(float(res @ res) / res.size)
    y_all = np.concatenate([p.y - np.mean(p.y) for p in prepared])
    spread = math.sqrt(float(y_all @ y_all) / y_all.size)
    states = tuple((float(theta[n_plant + 2 * i]), float(theta[n_plant + 2 * i + 1])) for i in range(len(prepared)))
    return RefinedFit(
        structure=structure, alpha=a, k_lin=kl, k_quad=kq, delta=d, delay_s=tau, std=std,
        rms_residual=rms, relative_residual=rms / spread if spread > 0 else math.inf, samples=n_samples,
        initial_states=states, success=bool(result.status > 0), message=str(result.message),
        evaluations=evaluations, fitted_delay=fit_delay, lag_s=max(lag, 0.0), fitted_lag=fit_lag,
        lag_choice="on" if fit_lag else "off", covariance=tuple(tuple(row) for row in cov.tolist()),
    )  # fmt: skip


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
            fits[Structure(s)] = refine(segments, structure=s, alpha=alpha, k_lin=k_lin, k_quad=k_quad, delta=delta,
                             delay_s=delay_s, **common)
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
