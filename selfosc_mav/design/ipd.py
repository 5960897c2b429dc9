"""I-PD design matching a 3rd-order model function (paper eqs. 10–14) and its stability analysis (§3.3).

The I-PD law (8), τ = K_I∫(x_ref − x)dt − K_P x − K_D ẋ, closed around α ẍ + ε ẋ = τ (7) gives (9); matching
it to G_m(s) = 1/(a3 s³ + a2 s² + a1 s + 1) gives (10):

    K_I = α̃/a3,   K_P = a1 α̃/a3,   K_D = K_D* − ε̃,   K_D* = a2 α̃/a3,

with ε̃ = k̃_x for a linear controller (11)/(13) and ε̃ = k̃_xx|ẋ| for a nonlinear one (12)/(14). In the
structure of Fig. 3 the constant part of the derivative channel is ``KD`` (K_D* − k̃_x linear, K_D* nonlinear)
and the |ẋ|-dependent part is ``k_nl`` = k̃_xx behind a limiter [0, ``rate_limit``].

Stability (§3.3), with identification errors p_k = (k̃ − k)/k ∈ [−p_k, p_k] and p_α = (α̃ − α)/α ∈
[−p_α, p_α] (defaults 0.2 and 0.1 as in the paper), in the worst case p_k = +p_k, p_α = −p_α:

* (20): α̃/α > a3/(a1 a2); worst case α̃/α = 1 − p_α.
* (22)/(23), linear model & controller: k̃_x/α̃ < (1 + p_k)/p_k · (a2/a3 − 1/(a1 (1 − p_α))), which for the
  default bounds is (2/3)(9 a1 a2 − 10 a3)/(a1 a3), the paper's (23).
* (24), affine model & linear controller: the extra k_xx|ẋ| ≥ 0 only helps; worst case |ẋ| = 0 is (23).
* (26)/(27), nonlinear model & controller: |ẋ| < α̃/k̃_xx · (1 + p_k)/p_k · (a2/a3 − 1/(a1 (1 − p_α))), used as
  the upper limit of the derivative-channel limiter.
* (28), affine model & nonlinear controller: the model's own k_x adds to the right-hand side; with
  k_x ≥ k̃_x/(1 + p_k) the limit becomes that of (26) plus k̃_x/(p_k k̃_xx).
* ``controller="affine"`` (beyond the paper: both k̃_x and k̃_xx compensated) from (19):
  |ẋ| < (α̃ (1 + p_k)/p_k (a2/a3 − 1/(a1 (1 − p_α))) − k̃_x)/k̃_xx.

Negative K_D: a linear design whose model function is slower than the plant's own damping has
K_D = K_D* − k̃_x < 0 (the paper's FALCON yaw design, Table 2 row 1 with Bessel ω0 = 1.5, is such a case:
K_D ≈ −10.3). The closed loop still has the positive damping K_D* and the stability conditions already cover
errors in k̃_x, so by default (``negative_kd="allow"``) the value is kept and flagged (``kd_negative``, a
note); ``"clamp"`` sets K_D = 0 (flag ``kd_clamped``: the loop is then more damped than G_m and condition
(18)/(19) holds trivially), ``"error"`` raises :class:`~selfosc_mav.errors.DesignError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field, field_serializer

from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError, DesignError, UnstableDesignError

__all__ = ["Condition20", "ErrorBounds", "IPDDesign", "StabilityCheck", "design_ipd"]

NegativeKdPolicy = Literal["allow", "clamp", "error"]


@dataclass(frozen=True)
class ErrorBounds:
    """Assumed bounds on the relative identification errors (paper §3.3: |p_k| ≤ 0.2, |p_α| ≤ 0.1).

    Parameters
    ----------
    p_k : float
        Bound on |(k̃ − k)/k| for the drag parameter, in (0, 1).
    p_alpha : float
        Bound on |(α̃ − α)/α|, in [0, 1).
    """

    p_k: float = 0.2
    p_alpha: float = 0.1

    def __post_init__(self) -> None:
        if not math.isfinite(self.p_k) or not 0.0 < self.p_k < 1.0:
            raise ConfigError(f"error bound p_k must be in (0, 1), got {self.p_k!r}")
        if not math.isfinite(self.p_alpha) or not 0.0 <= self.p_alpha < 1.0:
            raise ConfigError(f"error bound p_alpha must be in [0, 1), got {self.p_alpha!r}")


class Condition20(BaseModel):
    """Condition (20): the worst-case α̃/α = 1 − p_α must exceed a3/(a1 a2)."""

    model_config = ConfigDict(frozen=True)

    lhs: float
    rhs: float
    ok: bool


class StabilityCheck(BaseModel):
    """Verdict of the stability analysis of §3.3.

    Attributes
    ----------
    condition : str
        Equation of the deciding condition: ``"23"`` (linear), ``"24"`` (affine model, linear controller),
        ``"27"`` (nonlinear), ``"28"`` (affine model, nonlinear controller), ``"19"`` (affine controller).
    lhs : float or None
        Left-hand side: k̃_x/α̃ [1/s] for "23"/"24"; None for the rate conditions, whose left-hand side
        |ẋ| is kept below ``rhs`` by the limiter.
    rhs : float
        Right-hand side: the bound on k̃_x/α̃ [1/s], or the rate limit on |ẋ| [units of x per s].
    stable : bool
        Main condition holds (for rate conditions: a positive limit exists) **and** condition (20) holds.
    statement : str
        Human-readable inequality, e.g. ``"k_x/alpha = 3.7797 < 17.8411"``.
    condition20 : Condition20
        Condition (20); also as ``condition20_lhs`` (worst-case α̃/α = 1 − p_α), ``condition20_rhs`` (the
        bound a3/(a1 a2)) and ``condition20_ok``.
    """

    model_config = ConfigDict(frozen=True)

    condition: str
    lhs: float | None
    rhs: float
    stable: bool
    statement: str
    condition20: Condition20

    @property
    def condition20_lhs(self) -> float:
        """Worst-case α̃/α = 1 − p_α."""
        return self.condition20.lhs

    @property
    def condition20_rhs(self) -> float:
        """The bound a3/(a1 a2) of (20)."""
        return self.condition20.rhs

    @property
    def condition20_ok(self) -> bool:
        """(20) holds."""
        return self.condition20.ok


class IPDDesign(BaseModel):
    """I-PD gains for the Fig. 3 structure, with the stability verdict.

    JSON: the fields, with the model function as {kind, omega0, norm} and the model parameters it was made
    from as ``identified`` {alpha, k_lin, k_quad}.

    Units: gains are in command units per unit of x (per rad or per m), e.g. KI in command/(rad·s), KP in
    command/rad, KD and KD_star in command·s/rad, k_nl in command·s²/rad², rate_limit in rad/s (m/s for
    heave), delta_ff in command units.

    Attributes
    ----------
    structure : Structure
        Assumed plant structure: ``"linear"`` (1), ``"nonlinear"`` (2) or ``"affine"`` (15).
    controller : Structure
        Controller type: ``"linear"`` (11)/(13), ``"nonlinear"`` (12)/(14), ``"affine"`` (both channels).
    KI, KP : float
        Integral and proportional gains, eq. (10).
    KD : float
        Constant derivative gain: K_D* − k̃_x (linear/affine controller) or K_D* (nonlinear); 0 if clamped.
    KD_star : float
        K_D* = a2 α̃/a3, the part of K_D common to all designs (Fig. 3).
    k_nl : float
        k̃_xx of the |ẋ|ẋ channel (0 for a linear controller).
    rate_limit : float or None
        Upper limit of the derivative-channel limiter, eq. (26)/(27)/(28); None when there is no channel.
    delta_ff : float
        Bias feed-forward δ̃ (command units), added to the output (§3.2).
    a1, a2, a3 : float
        Model-function coefficients (of ``model``).
    model : ModelFunction
        The model function.
    alpha, k_lin, k_quad : float
        Model parameters the design was made from.
    bounds : ErrorBounds
        Error bounds used in the stability analysis.
    stability : StabilityCheck
        Verdict.
    kd_negative : bool
        K_D* − k̃_x was negative (see module docstring).
    kd_clamped : bool
        K_D was clamped to 0 (``negative_kd="clamp"``).
    notes : tuple of str
        Warnings for a human reader.
    """

    model_config = ConfigDict(frozen=True)

    structure: Structure
    controller: Structure
    KI: float
    KP: float
    KD: float
    KD_star: float
    k_nl: float
    rate_limit: float | None
    delta_ff: float
    model: ModelFunction
    alpha: float = Field(exclude=True)
    k_lin: float = Field(exclude=True)
    k_quad: float = Field(exclude=True)
    bounds: ErrorBounds
    stability: StabilityCheck
    kd_negative: bool = False
    kd_clamped: bool = False
    notes: tuple[str, ...] = ()

    @computed_field  # type: ignore[prop-decorator]
    @property
    def a1(self) -> float:
        """Model-function coefficient of s [s]."""
        return self.model.a1

    @computed_field  # type: ignore[prop-decorator]
    @property
    def a2(self) -> float:
        """Model-function coefficient of s² [s²]."""
        return self.model.a2

    @computed_field  # type: ignore[prop-decorator]
    @property
    def a3(self) -> float:
        """Model-function coefficient of s³ [s³]."""
        return self.model.a3

    @computed_field  # type: ignore[prop-decorator]
    @property
    def identified(self) -> dict[str, float]:
        """The model parameters the design was made from."""
        return {"alpha": self.alpha, "k_lin": self.k_lin, "k_quad": self.k_quad}

    @field_serializer("model")
    def _model_summary(self, mf: ModelFunction) -> dict[str, object]:
        """The model function in the JSON: its family, ω0 and normalization (a1..a3 are fields of their own)."""
        return {"kind": mf.kind, "omega0": mf.omega0_rad_s, "norm": mf.norm}

    @property
    def stable(self) -> bool:
        """Shortcut for ``stability.stable``."""
        return self.stability.stable

    def raise_if_unstable(self) -> None:
        """Raise :class:`UnstableDesignError` with the numbers if the stability analysis rejects the design."""
        if not self.stability.stable:
            s = self.stability
            raise UnstableDesignError(
                f"design rejected by condition ({s.condition}): {s.statement}; condition (20): "
                f"{s.condition20_lhs:.4g} > {s.condition20_rhs:.4g} is {s.condition20_ok}"
            )


def _check_number(name: str, value: float | None, *, positive: bool = False, required: bool = True) -> float:
    if value is None:
        if required:
            raise ConfigError(f"{name} is required for this design")
        return 0.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if positive and value <= 0.0:
        raise ConfigError(f"{name} must be > 0, got {value!r}")
    if value < 0.0:
        raise ConfigError(f"{name} must be >= 0 (a drag cannot be negative), got {value!r}")
    return float(value)


def _robust_margin(mf: ModelFunction, bounds: ErrorBounds) -> float:
    """(1 + p_k)/p_k · (a2/a3 − 1/(a1 (1 − p_α))): the worst-case bound of (22)/(26) divided by α̃."""
    return (1.0 + bounds.p_k) / bounds.p_k * (mf.a2 / mf.a3 - 1.0 / (mf.a1 * (1.0 - bounds.p_alpha)))


def design_ipd(
    alpha: float,
    k_lin: float | None,
    k_quad: float | None,
    delta: float | None,
    structure: str,
    model_fn: ModelFunction,
    bounds: ErrorBounds | None = None,
    *,
    controller: str | None = None,
    negative_kd: str = "allow",
) -> IPDDesign:
    """Design the I-PD controller of Fig. 3 for an identified model and check its stability (§3.3).

    Parameters
    ----------
    alpha : float
        α̃ (eq. 3), > 0.
    k_lin : float or None
        k̃_x (eq. 4), ≥ 0; required for a linear or affine controller.
    k_quad : float or None
        k̃_xx (eq. 5), > 0; required for a nonlinear or affine controller.
    delta : float or None
        δ̃ (eq. 6) for the feed-forward; None means 0.
    structure : {"linear", "nonlinear", "affine"}
        Plant structure assumed: model (1), (2) or the affine (15).
    model_fn : ModelFunction
        Target closed loop G_m.
    bounds : ErrorBounds, optional
        Identification error bounds (default |p_k| ≤ 0.2, |p_α| ≤ 0.1).
    controller : {"linear", "nonlinear", "affine"}, optional
        Controller type; defaults to the structure. On the affine model the paper's choices are "linear"
        (condition 24) and "nonlinear" (condition 28); the default "affine" compensates both k̃_x and
        k̃_xx (condition 19 in the worst case).
    negative_kd : {"allow", "clamp", "error"}
        What to do when K_D* − k̃_x < 0 (see module docstring).

    Returns
    -------
    IPDDesign
        Also when the stability analysis rejects it (``stability.stable`` False, see
        :meth:`IPDDesign.raise_if_unstable`).

    Raises
    ------
    ConfigError
        Implausible inputs (α ≤ 0, negative drag, unknown structure/controller/policy), each named.
    DesignError
        K_D < 0 with ``negative_kd="error"``.
    """
    bounds = bounds if bounds is not None else ErrorBounds()
    if not isinstance(model_fn, ModelFunction):
        raise ConfigError(f"model_fn must be a ModelFunction, got {model_fn!r}")
    if structure not in ("linear", "nonlinear", "affine"):
        raise ConfigError(f"unknown model structure {structure!r}; use 'linear', 'nonlinear' or 'affine'")
    if controller is None:
        controller = structure  # for the affine model: compensate both identified drags
    if controller not in ("linear", "nonlinear", "affine"):
        raise ConfigError(f"unknown controller type {controller!r}; use 'linear', 'nonlinear' or 'affine'")
    if structure != "affine" and controller != structure:
        raise ConfigError(
            f"controller {controller!r} on structure {structure!r}: the paper designs the controller of the "
            "assumed structure (Proposition 3); use structure='affine' to combine them"
        )
    if negative_kd not in ("allow", "clamp", "error"):
        raise ConfigError(f"unknown negative_kd policy {negative_kd!r}; use 'allow', 'clamp' or 'error'")
    a = _check_number("alpha (inertia)", alpha, positive=True)
    needs_lin = controller in ("linear", "affine") or structure == "affine"
    needs_quad = controller in ("nonlinear", "affine") or structure == "affine"
    kx = _check_number("k_lin (linear drag)", k_lin, required=needs_lin)
    kxx = _check_number(
        "k_quad (quadratic drag)", k_quad, positive=controller != "linear", required=needs_quad
    )
    if delta is not None and (isinstance(delta, bool) or not math.isfinite(delta)):
        raise ConfigError(f"delta (bias) must be a finite number, got {delta!r}")
    ff = float(delta) if delta is not None else 0.0

    mf = model_fn
    ki = a / mf.a3  # eq. (10)
    kp = mf.a1 * a / mf.a3  # eq. (10)
    kd_star = mf.a2 * a / mf.a3  # K_D* of Fig. 3
    margin = _robust_margin(mf, bounds)
    c20_lhs = 1.0 - bounds.p_alpha
    c20_rhs = mf.condition20_bound
    c20_ok = c20_lhs > c20_rhs

    notes: list[str] = []
    rate_limit: float | None
    lhs: float | None
    if controller == "linear":
        kd = kd_star - kx
        k_nl = 0.0
        rate_limit = None
        lhs = kx / a
        rhs = margin
        condition = "24" if structure == "affine" else "23"
        main_ok = lhs < rhs
        statement = f"k_x/alpha = {lhs:.4f} {'<' if main_ok else '>='} {rhs:.4f}"
    else:
        kd = kd_star - kx if controller == "affine" else kd_star
        k_nl = kxx
        lhs = None
        if controller == "affine":
            rhs = (a * margin - kx) / kxx  # from (19), both channels compensated
            condition = "19"
        elif structure == "affine":
            rhs = a / kxx * margin + kx / (bounds.p_k * kxx)  # eq. (28) in the worst case
            condition = "28"
        else:
            rhs = a / kxx * margin  # eq. (26); (27) for the default bounds
            condition = "27"
        main_ok = rhs > 0.0
        rate_limit = rhs if main_ok else 0.0
        statement = (
            f"|xdot| < {rhs:.4f} (derivative-channel limit)" if main_ok
            else f"no positive rate limit: bound {rhs:.4f} <= 0"
        )  # fmt: skip

    kd_negative = kd < 0.0
    kd_clamped = False
    if kd_negative:
        msg = (
            f"K_D = K_D* - k_x = {kd_star:.6g} - {kx:.6g} = {kd:.6g} < 0: the model function asks for less "
            "damping than the plant has"
        )
        if negative_kd == "error":
            raise DesignError(msg + " (negative_kd='error')")
        if negative_kd == "clamp":
            kd = 0.0
            kd_clamped = True
            notes.append(msg + "; clamped to 0, the closed loop is more damped than the model function")
        else:
            notes.append(msg + "; kept (the closed loop still has damping K_D*)")
    if not c20_ok:
        notes.append(f"condition (20) fails: worst-case alpha~/alpha = {c20_lhs:.4g} <= {c20_rhs:.4g}")
    stability = StabilityCheck(
        condition=condition,
        lhs=lhs,
        rhs=rhs,
        stable=bool(main_ok and c20_ok),
        statement=statement,
        condition20=Condition20(lhs=c20_lhs, rhs=c20_rhs, ok=c20_ok),
    )
    return IPDDesign(
        structure=structure,
        controller=controller,
        KI=ki,
        KP=kp,
        KD=kd,
        KD_star=kd_star,
        k_nl=k_nl,
        rate_limit=rate_limit,
        delta_ff=ff,
        model=mf,
        alpha=a,
        k_lin=kx,
        k_quad=kxx,
        bounds=bounds,
        stability=stability,
        kd_negative=kd_negative,
        kd_clamped=kd_clamped,
        notes=tuple(notes),
    )
