"""Pure design: model functions, I-PD gains and stability conditions (paper §3), the I-PD controller law."""

from selfosc_mav.design.controller import IPDController
from selfosc_mav.design.ipd import ErrorBounds, IPDDesign, StabilityCheck, design_ipd
from selfosc_mav.design.model_function import MODEL_KINDS, ModelFunction, model_function

__all__ = [
    "MODEL_KINDS",
    "ErrorBounds",
    "IPDController",
    "IPDDesign",
    "ModelFunction",
    "StabilityCheck",
    "design_ipd",
    "model_function",
]
