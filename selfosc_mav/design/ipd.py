"""I-PD design matching a 3rd-order model function (paper eqs. 10–14) and its stability analysis (§3.3).

The I-PD law (8), τ = K_I∫(x_ref − x)dt − K_P x − K_D ẋ, closed around α ẍ + ε ẋ = τ (7) gives (9); matching
it to G_m(s) = 1/(a3 s³ + a2 s² + a1 s + 1) gives (10):

    K_I = α̃/a3,   K_P = a1 α̃/a3,   K_D = K_D* − ε̃,   K_D* = a2 α̃/a3,

with ε̃ = k̃_x for a linear controller (11)/(13) and ε̃ = k̃_xx|ẋ| for a nonlinear one (12)/(14). In the
structure of Fig. 3 the constant part of the derivative channel is ``KD`` (K_D* − k̃_x linear, K_D* nonlinear)
and the |ẋ|-dependent part is ``k_nl`` = k̃_xx behind a limiter [0, ``rate_limit``].

The stability conditions (§3.3) are checked by :mod:`selfosc_mav.design.stability`; its
:class:`ErrorBounds` and :class:`StabilityCheck` are importable from here too.

Negative K_D: a linear design whose model function is slower than the plant's own damping has
K_D = K_D* − k̃_x < 0 (the paper's FALCON yaw design, Table 2 row 1 with Bessel ω0 = 1.5, is such a case:
K_D ≈ −10.3). The closed loop still has the positive damping K_D* and the stability conditions already cover
errors in k̃_x, so by default (``negative_kd="allow"``) the value is kept and flagged (``kd_negative``, a
note); ``"clamp"`` sets K_D = 0 (flag ``kd_clamped``: the loop is then more damped than G_m and condition
(18)/(19) holds trivially), ``"error"`` raises :class:`~selfosc_mav.errors.DesignError`.

Thruster map (``actuator``, :class:`~selfosc_mav.ident.actuator.ThrusterMap`): when the identified plant
α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = f is in the map's normalized force units, so is the design: the equations are
the same, every gain is a force per unit of x, and the k̃_xx|ẋ|ẋ compensation and the feed-forward δ̃ are
forces, applied before the inverse map u = map⁻¹(v) the controller sends (docs/contracts.md, "Thruster-map
compensation"). The design keeps the map so that the dialect writes it with the gains.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field, field_serializer

from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.design.omega0 import Omega0Choice
from selfosc_mav.design.stability import Condition20, ErrorBounds, StabilityCheck, check_stability
from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError, DesignError, UnstableDesignError
from selfosc_mav.ident.actuator import ThrusterMap

__all__ = ["Condition20", "ErrorBounds", "IPDDesign", "StabilityCheck", "design_ipd"]

NegativeKdPolicy = Literal["allow", "clamp", "error"]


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
        Model-function coefficients.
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
    actuator : ThrusterMap or None
        The thruster map the gains are designed through (they are in its force units); None: the plant is in
        command units (a linear actuator). In the JSON only when set.
    omega0_choice : Omega0Choice or None
        How ω0 was chosen when the profile or the user asked for ``auto`` (:mod:`selfosc_mav.design.omega0`);
        None (and not in the JSON) when it was given.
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
    a1: float
    a2: float
    a3: float
    model: ModelFunction
    alpha: float = Field(exclude=True)
    k_lin: float = Field(exclude=True)
    k_quad: float = Field(exclude=True)
    bounds: ErrorBounds
    stability: StabilityCheck
    kd_negative: bool = False
    kd_clamped: bool = False
    notes: tuple[str, ...] = ()
    actuator: ThrusterMap | None = Field(default=None, exclude_if=lambda v: v is None)
    omega0_choice: Omega0Choice | None = Field(default=None, exclude_if=lambda v: v is None)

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


def design_ipd(
    alpha: float,
    k_lin: float | None,
    k_quad: float | None,
    delta: float | None,
    structure: Structure | str,
    model_fn: ModelFunction,
    bounds: ErrorBounds | None = None,
    *,
    controller: Structure | str | None = None,
    negative_kd: str = "allow",
    actuator: ThrusterMap | None = None,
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
    actuator : ThrusterMap, optional
        The thruster map the identified plant is in force units of (module docstring); None = linear, the
        plant in command units.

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
    structure, controller = Structure(structure), Structure(controller)
    a = _check_number("alpha (inertia)", alpha, positive=True)
    needs_lin = controller in (Structure.LINEAR, Structure.AFFINE) or structure == Structure.AFFINE
    needs_quad = controller in (Structure.NONLINEAR, Structure.AFFINE) or structure == Structure.AFFINE
    kx = _check_number("k_lin (linear drag)", k_lin, required=needs_lin)
    kxx = _check_number("k_quad (quadratic drag)", k_quad, positive=controller != Structure.LINEAR, required=needs_quad)
    if delta is not None and (isinstance(delta, bool) or not math.isfinite(delta)):
        raise ConfigError(f"delta (bias) must be a finite number, got {delta!r}")
    ff = float(delta) if delta is not None else 0.0

    mf = model_fn
    ki = a / mf.a3  # eq. (10)
    kp = mf.a1 * a / mf.a3  # eq. (10)
    kd_star = mf.a2 * a / mf.a3  # K_D* of Fig. 3
    stability = check_stability(structure, controller, a, kx, kxx, mf, bounds)
    notes: list[str] = []
    rate_limit: float | None
    if controller == Structure.LINEAR:
        kd = kd_star - kx
        k_nl = 0.0
        rate_limit = None
    else:
        kd = kd_star - kx if controller == Structure.AFFINE else kd_star
        k_nl = kxx
        rate_limit = stability.rhs if stability.rhs > 0.0 else 0.0  # the limiter of (26)/(27)/(28)/(19)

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
    if actuator is not None and not actuator.linear:
        notes.append(
            f"gains in the thruster map's force units (dead band {actuator.dead_band:.4g}, exponent "
            f"{actuator.exponent:.3g}, reverse {actuator.reverse_ratio:.3g}, {actuator.source}): the controller "
            "must send the map's inverse of its output"
        )
    if not stability.condition20_ok:
        notes.append(
            f"condition (20) fails: worst-case alpha~/alpha = {stability.condition20_lhs:.4g} <= "
            f"{stability.condition20_rhs:.4g}"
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
        a1=mf.a1,
        a2=mf.a2,
        a3=mf.a3,
        model=mf,
        alpha=a,
        k_lin=kx,
        k_quad=kxx,
        bounds=bounds,
        stability=stability,
        kd_negative=kd_negative,
        kd_clamped=kd_clamped,
        notes=tuple(notes),
        actuator=actuator,
    )
