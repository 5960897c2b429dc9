"""Pure identification: relay describing function, limit-cycle analysis, estimators, model selection."""

from selfosc_mav.ident.estimators import Estimates, estimate_parameters, estimates_from_oscillation
from selfosc_mav.ident.limit_cycle import LimitCycle, LimitCycleTracker, analyze_limit_cycle, is_steady
from selfosc_mav.ident.model_select import AffineModel, ModelChoice, choose_model, choose_primary, solve_affine
from selfosc_mav.ident.relay import HysteresisRelay, RelaySettings, describing_function

__all__ = [
    "AffineModel",
    "Estimates",
    "HysteresisRelay",
    "LimitCycle",
    "LimitCycleTracker",
    "ModelChoice",
    "RelaySettings",
    "analyze_limit_cycle",
    "choose_model",
    "choose_primary",
    "describing_function",
    "estimate_parameters",
    "estimates_from_oscillation",
    "is_steady",
    "solve_affine",
]
