"""Model structure from two relay experiments (paper section 4) and the affine model (15).

The paper's rule: of two experiments, the one whose X_m/x_a is closest to 1.5 identifies the parameters
(the *primary*); the other (*secondary*) tells the structure. If k̃_x changed less between them than k̃_xx,
the drag is linear (model 1), otherwise quadratic (model 2). α̃ should agree between the two, which shows that
both experiments are reliable.

Beyond the paper: the describing function of k_x ẋ + k_xx|ẋ|ẋ for ẋ = X ω cos ωt is the equivalent linear
damping k_x + (8/(3π))·k_xx·X·ω. Each experiment's k̃_x (eq. 4) is such an equivalent damping at its own X_m·ω,
so two experiments give two linear equations in the two unknowns k_x and k_xx of the affine model (15).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, field_serializer

from selfosc_mav.enums import Structure
from selfosc_mav.errors import ConfigError
from selfosc_mav.ident.estimators import Estimates

__all__ = ["AffineModel", "ModelChoice", "choose_model", "choose_primary", "solve_affine"]

#: Equivalent-damping factor of the quadratic drag term under the describing function: 8/(3π).
QUAD_DF_FACTOR = 8.0 / (3.0 * math.pi)


def _ratio(experiment: Estimates | tuple[float, float]) -> float:
    if isinstance(experiment, Estimates):
        return experiment.amplitude_ratio
    amplitude, hysteresis = experiment
    if not hysteresis > 0.0:
        raise ConfigError(f"hysteresis must be > 0, got {hysteresis!r}")
    return float(amplitude) / float(hysteresis)


def choose_primary(experiments: Sequence[Estimates | tuple[float, float]], target_ratio: float = 1.5) -> int:
    """Index of the experiment whose X_m/x_a is closest to ``target_ratio`` (1.5 in the paper, section 4).

    Parameters
    ----------
    experiments : sequence of Estimates or (amplitude, hysteresis) pairs
        The experiments, as estimates or as (X_m, x_a) in the same units.
    target_ratio : float
        The ratio X_m/x_a aimed at.

    Returns
    -------
    int
        Index into ``experiments``; ties go to the earlier experiment.
    """
    if not experiments:
        raise ConfigError("choose_primary needs at least one experiment, got none")
    distances = [abs(_ratio(e) - target_ratio) for e in experiments]
    return int(np.argmin(distances))


class AffineModel(BaseModel):
    """Affine model (15) α ẍ + k_x ẋ + k_xx|ẋ|ẋ = τ solved from two experiments.

    Attributes
    ----------
    alpha : float
        α̃ of the primary experiment.
    k_lin, k_quad : float
        k_x and k_xx solving k̃_x,i = k_x + (8/(3π))·k_xx·X_m,i·ω_i for both experiments.
    condition_number : float
        Condition number of the 2×2 system (large: the two experiments are too alike).
    plausible : bool
        Both drags non-negative, to within 1e-3 of the larger experiment's equivalent damping (so that an
        exactly zero drag solved with rounding error still counts as plausible).
    """

    model_config = ConfigDict(frozen=True)

    alpha: float
    k_lin: float
    k_quad: float
    condition_number: float
    plausible: bool


class ModelChoice(BaseModel):
    """Outcome of the paper's structure rule, with the numbers that decided it.

    JSON: the fields, with each experiment summarized by α, k_x, k_xx, δ, X_m, ω and X_m/x_a.

    Attributes
    ----------
    structure : Structure
        ``linear`` (model 1) if |Δk_x| < |Δk_xx|, else ``nonlinear`` (quadratic drag, model 2); never affine.
    k_lin_change, k_quad_change, alpha_change : float
        Signed relative changes (secondary − primary)/primary.
    alpha_consistent : bool
        |alpha_change| within ``alpha_tol`` (default 10 %, the paper's |p_α| bound).
    primary, secondary : Estimates
        The two experiments.
    affine : AffineModel or None
        Affine model (15); None when both experiments have the same X_m·ω (singular system).
    """

    model_config = ConfigDict(frozen=True)

    structure: Structure
    k_lin_change: float
    k_quad_change: float
    alpha_change: float
    alpha_consistent: bool
    primary: Estimates
    secondary: Estimates
    affine: AffineModel | None

    @field_serializer("primary", "secondary")
    def _summary(self, e: Estimates) -> dict[str, float]:
        """An experiment in the JSON: its estimates and the point of the limit cycle they were made at."""
        return {"alpha": e.alpha, "k_lin": e.k_lin, "k_quad": e.k_quad, "delta": e.delta,
                "amplitude": e.amplitude, "omega_rad_s": e.omega_rad_s, "amplitude_ratio": e.amplitude_ratio}


def solve_affine(primary: Estimates, secondary: Estimates) -> AffineModel | None:
    """Solve the affine model (15) from the equivalent linear damping of two experiments.

    Returns None if the two experiments have the same X_m·ω to within 1e-9 relative (no information).
    """
    v1 = primary.amplitude * primary.omega_rad_s
    v2 = secondary.amplitude * secondary.omega_rad_s
    if abs(v1 - v2) <= 1e-9 * max(abs(v1), abs(v2)):
        return None
    a = np.array([[1.0, QUAD_DF_FACTOR * v1], [1.0, QUAD_DF_FACTOR * v2]])
    b = np.array([primary.k_lin, secondary.k_lin])
    k_lin, k_quad = (float(v) for v in np.linalg.solve(a, b))
    tol = 1e-3 * max(abs(primary.k_lin), abs(secondary.k_lin))
    return AffineModel(
        alpha=primary.alpha,
        k_lin=k_lin,
        k_quad=k_quad,
        condition_number=float(np.linalg.cond(a)),
        plausible=k_lin >= -tol and QUAD_DF_FACTOR * k_quad * max(v1, v2) >= -tol,
    )


def _rel(new: float, old: float, name: str) -> float:
    if old == 0.0:
        raise ConfigError(f"primary experiment has {name} = 0; relative change undefined")
    return (new - old) / old


def choose_model(primary: Estimates, secondary: Estimates, alpha_tol: float = 0.1) -> ModelChoice:
    """Choose the model structure by the paper's rule (section 4) and solve the affine model (15).

    Parameters
    ----------
    primary : Estimates
        The identifying experiment (X_m/x_a closest to 1.5, see :func:`choose_primary`).
    secondary : Estimates
        The experiment used to decide the structure.
    alpha_tol : float
        Largest relative change of α̃ regarded as agreement.
    """
    dk = _rel(secondary.k_lin, primary.k_lin, "k_lin")
    dkk = _rel(secondary.k_quad, primary.k_quad, "k_quad")
    da = _rel(secondary.alpha, primary.alpha, "alpha")
    structure = Structure.LINEAR if abs(dk) < abs(dkk) else Structure.NONLINEAR
    return ModelChoice(
        structure=structure,
        k_lin_change=dk,
        k_quad_change=dkk,
        alpha_change=da,
        alpha_consistent=abs(da) <= alpha_tol,
        primary=primary,
        secondary=secondary,
        affine=solve_affine(primary, secondary),
    )
