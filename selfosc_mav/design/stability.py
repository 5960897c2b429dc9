"""The stability analysis of an I-PD design (paper §3.3), robust to bounded identification errors.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict

from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError

__all__ = ["Condition20", "ErrorBounds", "StabilityCheck", "check_stability"]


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


def robust_margin(mf: ModelFunction, bounds: ErrorBounds) -> float:
    """(1 + p_k)/p_k · (a2/a3 − 1/(a1 (1 − p_α))): the worst-case bound of (22)/(26) divided by α̃."""
    return (1.0 + bounds.p_k) / bounds.p_k * (mf.a2 / mf.a3 - 1.0 / (mf.a1 * (1.0 - bounds.p_alpha)))


def check_stability(
    structure: Structure, controller: Structure, alpha: float, k_lin: float, k_quad: float, mf: ModelFunction,
    bounds: ErrorBounds,
) -> StabilityCheck:  # fmt: skip
    """The deciding condition of §3.3 for a design of ``controller`` on the ``structure`` model, and (20).

    Parameters
    ----------
    structure, controller : Structure
        Plant structure assumed and controller type (see :func:`selfosc_mav.design.ipd.design_ipd`).
    alpha, k_lin, k_quad : float
        α̃, k̃_x, k̃_xx the design is made from (k̃_xx > 0 unless the controller is linear).
    mf : ModelFunction
        The model function.
    bounds : ErrorBounds
        The identification error bounds.

    Returns
    -------
    StabilityCheck
        For a rate condition (nonlinear or affine controller), ``rhs`` is the derivative-channel limit.
    """
    margin = robust_margin(mf, bounds)
    c20_lhs = 1.0 - bounds.p_alpha
    c20_rhs = mf.condition20_bound
    c20_ok = c20_lhs > c20_rhs
    lhs: float | None
    if controller == Structure.LINEAR:
        lhs = k_lin / alpha
        rhs = margin
        condition = "24" if structure == Structure.AFFINE else "23"
        main_ok = lhs < rhs
        statement = f"k_x/alpha = {lhs:.4f} {'<' if main_ok else '>='} {rhs:.4f}"
    else:
        lhs = None
        if controller == Structure.AFFINE:
            rhs = (alpha * margin - k_lin) / k_quad  # from (19), both channels compensated
            condition = "19"
        elif structure == Structure.AFFINE:
            rhs = alpha / k_quad * margin + k_lin / (bounds.p_k * k_quad)  # eq. (28) in the worst case
            condition = "28"
        else:
            rhs = alpha / k_quad * margin  # eq. (26); (27) for the default bounds
            condition = "27"
        main_ok = rhs > 0.0
        statement = (
            f"|xdot| < {rhs:.4f} (derivative-channel limit)" if main_ok
            else f"no positive rate limit: bound {rhs:.4f} <= 0"
        )  # fmt: skip
    return StabilityCheck(
        condition=condition, lhs=lhs, rhs=rhs, stable=bool(main_ok and c20_ok), statement=statement,
        condition20=Condition20(lhs=c20_lhs, rhs=c20_rhs, ok=c20_ok),
    )  # fmt: skip
