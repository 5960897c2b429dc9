"""From an I-PD design to a stock ArduSub's own cascade gains, and back (reference ardusub-mavlink.md §6, §7).

The cascades themselves (names, ranges, gain sets, their I-PD equivalents K_I, K_P, K_D and the ẍ feedback
K_A) are in :mod:`selfosc_mav.design.ardusub_gains`, their closed loop and predicted NISE in
:mod:`selfosc_mav.design.ardusub_loop`; this module maps a design.

Mapping (design → cascade)
--------------------------
The target is the model function's denominator: c3/c0 = a3, c2/c0 = a2, c1/c0 = a1 for the closed loop's
coefficients c_i. Four ArduSub gains against three equations leave one free choice in each axis; it is the
ẍ-feedback gain (ATC_RAT_YAW_D, resp. the acceleration P). Given it, K_I = (α + K_A)/a3 (the acceleration
feedback acts like added mass/inertia and is accounted for here), K_P = a1·K_I, K_D = a2·K_I − ε, and the
remaining gains follow from a cubic: yaw −Kd·K_a³ + K_D·K_a² − K_P·K_a + K_I = 0 (with Kd = 0 the reference's
quadratic K_D·K_a² − K_P·K_a + K_I = 0), depth −i_a³ + K_D·i_a² − K_P·p_a·i_a + p_a²·K_I = 0.

* **Exact solutions exist** (a real positive root with every gain inside ArduSub's documented range,
  :data:`YAW_RANGES`, :data:`DEPTH_RANGES_47`): the free gain is scanned over its range and the solution whose
  *predicted step response* (poles of G_m, plus the cascade's zeros, below) has the smallest NISE against the
  model function is taken.
* **No exact solution** (e.g. K_D < 0, as the paper's own FALCON yaw design has; K_P² < 4·K_D·K_I with
  Kd = 0, which is the case of every Bessel design on a plant with little damping; or roots outside the
  ranges): the **feasibility criterion** is least squares on the logarithms of the normalized
  characteristic-polynomial coefficients, Σ_i (ln(c_i/c0) − ln a_i)², i = 1..3, minimized over the box of
  documented ranges (bounded L-BFGS-B from several starts, ArduSub's defaults among them). Ties (a
  one-parameter family of minima) are broken by the predicted NISE. The result's poles, zeros and predicted
  NISE are reported, so a user sees how far from the model function the stock structure lands.

NISE = ∫(y − y_m)² dt / ∫(1 − y_m)² dt over 12/ω0 — the metric of tune.py's verification step.

On the identified nonlinear plant
---------------------------------
Given the identified thruster map or plant (``map_design(..., actuator=, plant=)``), the polynomial-matching
solution above is only the start: the verification step is simulated with the firmware's cascade at its loop rate
(saturation, clamp, filters, FF, dead band, u|u| thrust: :mod:`selfosc_mav.design.ardusub_cascade`) and its NISE
minimised over the documented ranges (:mod:`selfosc_mav.design.ardusub_cascade_map`); ``nise_predicted`` and
``nise_defaults`` are then that simulation's. Poles, zeros and the equivalents stay the linear view of the result.

What differs from a true I-PD
-----------------------------
* **Proportional on error.** ArduSub's P terms act on the error (angle P → rate demand; position P →
  velocity demand), not on the measurement, so the reference path has zeros the I-PD has not: yaw
  R(s)·(s + K_a) with R(s) = Kd s² + Kp s + Ki (target-rate feed-forward on, ``ATC_RATE_FF_ENAB`` = 1), depth
  (d_a s² + p_a s + i_a)·P_v·P_z. In yaw ArduSub's input shaping is a first-order prefilter 1/(TC s + 1) on the
  heading target (``ATC_INPUT_TC``, 0–1 s; default 0.15 ≈ 1/K_a cancels the (s + K_a) zero exactly): the
  mapping chooses TC to cancel the slowest zero it can (within 0–1 s) and reports what is left. Note that
  ATC_INPUT_TC also shapes roll and pitch pilot input. Depth targets set by SET_POSITION_TARGET_GLOBAL_INT
  jump (no shaping), so the zero −i_a/p_a stays; it is part of the predicted NISE.
* **sqrt_controller.** The angle and position P are linear only for small errors (|e| < a_max/P²; yaw
  a_max = ATC_ACCEL_Y_MAX/2 capped at 120 °/s², depth PILOT_ACCEL_Z); beyond that the demand grows as a
  square root, and it is capped by ATC_RATE_Y_MAX / ATC_SLEW_YAW and PILOT_SPEED_UP/DN. The mapping is the
  small-error equivalent.
* **IMAX and filters.** The integrators saturate at ±IMAX (ATC_RAT_YAW_IMAX, PSC_ACCZ_IMAX / PSC_D_ACC_IMAX)
  and the PIDs filter target, error and derivative (ATC_RAT_YAW_FLTT/FLTE/FLTD, PSC_*_FLT*); the mapping
  ignores the filters (their poles are 5–20 Hz, far above the model function's ω0).
* **The k_xx channel** (k̃_xx·|ẋ|ẋ of a nonlinear design) has no ArduSub home: the plant is linearized as
  ε = k̃_x (linear/affine structure) + k̃_xx·``speed_ref`` (nonlinear/affine), ``speed_ref`` = 0 by default
  (small-signal: near the setpoint the quadratic drag vanishes); on large steps the quadratic drag then adds
  damping the model function does not have.
* **The bias δ** has no feed-forward parameter (MOT_THST_HOVER is forced to 0.5 in ArduSub): it is left to
  the integrator (rate-I in yaw, acceleration-I in depth) as its expected steady level. If ±IMAX could not
  hold 1.25·|δ̃|, IMAX is raised (within its range) and written too; otherwise it is left alone.
"""

from __future__ import annotations

import math
from collections.abc import Generator

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, computed_field, field_serializer

from selfosc_mav.axes import Axis, spec
from selfosc_mav.design.ardusub_cascade import FirmwareSettings
from selfosc_mav.design.ardusub_cascade_map import NiseRequest, run_steps, simulation_steps
from selfosc_mav.design.ardusub_cascade_spec import CASCADES, Cascade
from selfosc_mav.design.ardusub_gains import (
    DepthGains,
    Equivalent,
    Era,
    Gains,
    YawGains,
    check_ranges,
    in_range,
)
from selfosc_mav.design.ardusub_loop import characteristic_polynomial, closed_loop, predicted_nise
from selfosc_mav.design.ardusub_search import PASSES, nearest_cascade, poly_error
from selfosc_mav.design.ipd import IPDDesign
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import Structure
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel

FloatArray = NDArray[np.float64]

__all__ = ["ArduSubMapping", "map_design", "map_design_steps"]


class ArduSubMapping(BaseModel):
    """The cascade gains chosen for a design, and what the linear closed loop then does.

    JSON: the fields but ``gains`` (``params`` holds them by name), the plant as ``plant`` {alpha, damping},
    ``target``/``achieved`` as ``target_equivalent``/``achieved_equivalent``, and poles and zeros as
    [re, im] pairs.
    """

    model_config = ConfigDict(frozen=True, serialize_by_alias=True, use_attribute_docstrings=True)

    axis: Axis
    era: Era
    gains: YawGains | DepthGains = Field(exclude=True)
    params: dict[str, float]
    exact: bool
    """True: the closed loop's poles are exactly the model function's; False: least-squares nearest."""
    criterion: str
    alpha: float = Field(exclude=True)
    """α̃ of the linear plant the cascade was mapped on."""
    damping: float = Field(exclude=True)
    """ε, the plant's linear(ized) damping."""
    target: Equivalent = Field(serialization_alias="target_equivalent")
    """The I-PD equivalent the model function asks for, given the chosen acceleration feedback K_A."""
    achieved: Equivalent = Field(serialization_alias="achieved_equivalent")
    """The chosen cascade's I-PD equivalent."""
    poles: list[complex]
    zeros: list[complex]
    model_poles: list[complex]
    poly_error: float
    """Σ (ln(c_i/c0) − ln a_i)² of the closed loop's normalized characteristic polynomial (0 when exact)."""
    nise_predicted: float
    """Predicted NISE of the verification step: the linear closed loop's, or the simulated cascade's (module
    docstring)."""
    nise_defaults: float
    """Predicted NISE of ArduSub's default gains on the same identified plant (the same way)."""
    notes: tuple[str, ...] = ()

    @computed_field  # type: ignore[prop-decorator]
    @property
    def plant(self) -> dict[str, float]:
        """The linear plant α ẍ + ε ẋ = u the mapping was made for."""
        return {"alpha": self.alpha, "damping": self.damping}

    @field_serializer("poles", "zeros", "model_poles")
    def _pairs(self, values: list[complex]) -> list[list[float]]:
        """Complex numbers as [re, im] (JSON has none)."""
        return [[float(v.real), float(v.imag)] for v in values]


def _with_tc(gains: YawGains, alpha: float, damping: float, mf: ModelFunction) -> tuple[YawGains, float]:
    """The ATC_INPUT_TC (0–1 s) whose prefilter pole best cancels a reference-path zero (smallest NISE)."""
    zeros = np.roots(np.trim_zeros(gains.controller(), "f"))
    candidates = {0.15, 1.0 / gains.ang_p if gains.ang_p > 0 else 0.15}
    for z in zeros:
        if abs(z.imag) < 1e-9 and z.real < 0.0:
            candidates.add(-1.0 / float(z.real))
    best: tuple[YawGains, float] | None = None
    for tc in sorted(candidates):
        g = YawGains(gains.ang_p, gains.rat_p, gains.rat_i, gains.rat_d, min(max(tc, 0.0), 1.0), gains.imax)
        nise = predicted_nise(g, alpha, damping, mf, n=600)[0]
        if best is None or nise < best[1]:
            best = (g, nise)
    assert best is not None
    return best


def _finish(gains: Gains, alpha: float, damping: float, mf: ModelFunction, shape: bool) -> tuple[Gains, float]:
    if isinstance(gains, YawGains) and shape:
        return _with_tc(gains, alpha, damping, mf)
    return gains, predicted_nise(gains, alpha, damping, mf, n=600)[0]


def _exact_family(
    cascade: Cascade, alpha: float, damping: float, mf: ModelFunction, shape: bool, imax: float
) -> list[tuple[Gains, float]]:
    """In-range exact solutions over a grid of the free (ẍ-feedback) gain, each with its predicted NISE."""
    found: list[tuple[Gains, float]] = []
    for free in cascade.free_values:
        ki_ = (alpha + cascade.added_inertia(free)) / mf.a3
        for g in cascade.exact(ki_, mf.a1 * ki_, mf.a2 * ki_ - damping, float(free), imax):
            if in_range(g):
                found.append(_finish(g, alpha, damping, mf, shape))
    return found


def _bias_imax(cascade: Cascade, delta: float, era: Era) -> tuple[float, bool, str | None]:
    """IMAX (YawGains/DepthGains units) and whether it must be written to hold the bias δ̃."""
    default, hi = cascade.imax_default, cascade.imax_max
    need = 1.25 * abs(delta) * cascade.imax_per_command
    if need <= default:
        return default, False, None
    value = min(need, hi)
    note = f"bias {delta:.4g} needs a larger integrator limit: {cascade.imax_name[era]} raised"
    if need > hi:
        note += " to its maximum, which still cannot hold it (the vehicle will drift)"
    return value, True, note


def map_design(
    axis: Axis | str, design: IPDDesign, era: Era = "4.6", *, speed_ref: float = 0.0, shape: bool = True,
    actuator: ThrusterMap | None = None, plant: PlantModel | None = None, settings: FirmwareSettings | None = None,
    passes: tuple[tuple[int, float], ...] = PASSES,
) -> ArduSubMapping:  # fmt: skip
    """Map an I-PD design (paper eqs. 10–14) to ArduSub's cascade gains for ``axis`` (see module docstring).

    Parameters
    ----------
    axis : Axis
        ``yaw`` or ``heave`` (ValueError naming anything else).
    design : IPDDesign
        The design; its α̃, k̃_x, k̃_xx, δ̃ and model function are used (the I-PD gains themselves are what
        the model function asks of an I-PD and are re-derived here with the cascade's K_A).
    era : {"4.6", "4.7"}
        Parameter names and units of the depth controller.
    speed_ref : float
        Speed [rad/s or m/s] at which a quadratic drag is linearized (0 = small-signal).
    shape : bool
        Choose ATC_INPUT_TC to cancel a reference-path zero (yaw only); False keeps 0.15 s.
    actuator : ThrusterMap, optional
        The identified thruster map. With it or ``plant``, the gains are chosen and the NISE predicted by
        simulating the firmware's cascade on the nonlinear plant (:mod:`selfosc_mav.design.ardusub_cascade_map`),
        starting from the polynomial-matching solution; with neither, the linear mapping alone (as before).
    plant : PlantModel, optional
        The identified plant in the map's force units (default: the design's α̃, k̃_x, k̃_xx, δ̃). Without
        ``actuator`` the thrusters are taken as linear: on a vehicle with u|u| thrusters pass the identified map
        too (benchmarks/cascade.py ``--identified``: the command-unit fits of the recorded firmware runs chose
        depth gains far better than the linear mapping's, but yaw gains that were worse in the 3 runs of 7 at ω0 1).
    settings : FirmwareSettings, optional
        The vehicle's other cascade parameters (default: the firmware's defaults).
    passes : tuple of (population, spread)
        The simulation search's passes (:func:`~selfosc_mav.design.ardusub_cascade_map.choose_by_simulation`).

    Returns
    -------
    ArduSubMapping
        Never with a value outside the documented ranges.
    """
    [mapping] = run_steps([map_design_steps(axis, design, era, speed_ref=speed_ref, shape=shape, actuator=actuator,
                                            plant=plant, settings=settings, passes=passes)])  # fmt: skip
    return mapping


def map_design_steps(
    axis: Axis | str, design: IPDDesign, era: Era = "4.6", *, speed_ref: float = 0.0, shape: bool = True,
    actuator: ThrusterMap | None = None, plant: PlantModel | None = None, settings: FirmwareSettings | None = None,
    passes: tuple[tuple[int, float], ...] = PASSES,
) -> Generator[NiseRequest, FloatArray, ArduSubMapping]:  # fmt: skip
    """:func:`map_design` as steps: the simulations of its cascade search yielded
    (:func:`~selfosc_mav.design.ardusub_cascade_map.simulation_steps`), so that several designs' searches share them
    (:func:`~selfosc_mav.design.ardusub_cascade_map.run_steps`; none without a map or plant)."""
    axis = spec(axis).axis
    cascade = CASCADES[axis]
    mf = design.model
    alpha = float(design.alpha)
    eps = 0.0
    if design.structure in (Structure.LINEAR, Structure.AFFINE):
        eps += float(design.k_lin)
    if design.structure in (Structure.NONLINEAR, Structure.AFFINE):
        eps += float(design.k_quad) * speed_ref
    notes: list[str] = []
    if design.k_nl > 0.0:
        notes.append(
            f"the |x'|x' channel (k_xx {design.k_nl:.4g}) has no ArduSub parameter: the plant is linearized at "
            f"|x'| = {speed_ref:g}; larger steps see extra quadratic damping"
        )
    imax, write_imax, imax_note = _bias_imax(cascade, float(design.delta_ff), era)
    notes.append(f"bias {design.delta_ff:.4g} (command units) is left to the integrator as its steady level")
    if imax_note:
        notes.append(imax_note)

    family = _exact_family(cascade, alpha, eps, mf, shape, imax)
    chosen: Gains
    if family:
        chosen, nise = min(family, key=lambda item: item[1])
        exact = True
        criterion = (
            f"exact match of the model function's denominator; free choice ({cascade.free_gain}) by the "
            "smallest predicted NISE"
        )
    else:
        nearest = nearest_cascade(
            cascade.search, cascade.search_start, lambda x: cascade.build(x, imax), alpha, eps, mf
        )
        chosen, nise = _finish(nearest, alpha, eps, mf, shape)
        exact = False
        criterion = (
            "no exact solution within the documented ranges: least squares on ln of the normalized "
            "characteristic-polynomial coefficients over the range box, ties by predicted NISE"
        )
        notes.append("poles differ from the model function's (no in-range exact cascade)")
    nise = predicted_nise(chosen, alpha, eps, mf)[0]
    nise_def = predicted_nise(cascade.defaults, alpha, eps, mf)[0]
    if actuator is not None or plant is not None:
        plant = plant or PlantModel(alpha, float(design.k_lin), float(design.k_quad), float(design.delta_ff))
        sim = yield from simulation_steps(axis, cascade.sim_search, lambda x: cascade.sim_build(x, imax), chosen,
                                          cascade.defaults, plant, actuator, mf, settings, passes=passes)  # fmt: skip
        exact = exact and sim.gains == chosen
        chosen, nise, nise_def = sim.gains, sim.nise, sim.nise_defaults
        criterion = (
            "the simulated verification step (firmware cascade at its loop rate on the identified nonlinear plant "
            "and thruster map) nearest the model function: NISE minimised over the documented ranges, from the "
            f"polynomial-matching solution ({criterion}) and ArduSub's defaults"
        )
        notes.append(
            f"predicted NISE {sim.nise:.1%} from the simulated {_step_text(axis, sim.step)} step over "
            f"{sim.window_s:g} s (polynomial-matching gains {sim.nise_start:.1%}, ArduSub defaults "
            f"{sim.nise_defaults:.1%}); it assumes the identified plant, thruster map and a constant bias"
        )
    params = chosen.to_params(era, imax=write_imax)
    check_ranges(params)
    num, _ = closed_loop(chosen, alpha, eps)
    ka = chosen.equivalent().KA
    target_ki = (alpha + ka) / mf.a3
    target = Equivalent(KI=target_ki, KP=mf.a1 * target_ki, KD=mf.a2 * target_ki - eps, KA=ka)
    if target.KD < 0.0:
        notes.append(f"the model function asks for K_D = {target.KD:.4g} < 0, which the cascade cannot give")
    return ArduSubMapping(
        axis=axis, era=era, gains=chosen, params=params, exact=exact, criterion=criterion, alpha=alpha,
        damping=eps, target=target, achieved=chosen.equivalent(),
        poles=[complex(p) for p in np.roots(characteristic_polynomial(chosen, alpha, eps))],
        zeros=[complex(z) for z in np.roots(num)] if len(num) > 1 else [],
        model_poles=[complex(p) for p in np.roots(list(mf.denominator))],
        poly_error=poly_error(chosen, alpha, eps, mf), nise_predicted=nise, nise_defaults=nise_def,
        notes=tuple(notes),
    )  # fmt: skip


def _step_text(axis: Axis, step: float) -> str:
    return f"{math.degrees(step):.3g}°" if axis is Axis.YAW else f"{step:.3g} m"
