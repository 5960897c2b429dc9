"""Stock ArduSub gains chosen on the identified nonlinear plant (issue 13: "choose the cascade gains by simulating
the identified nonlinear plant with the firmware's cascade and minimising the step's error against the model
function").

The polynomial-matching cascade of :mod:`selfosc_mav.design.ardusub` is exact only for the linear small-signal
loop. On a vehicle with u|u| thrusters and a dead band, a thrust-saturated depth step and a square-root angle
controller, its step differs from the model function's (the firmware traces: stock depth predicted 53.6 %,
measured 68.8 %). Here the verification step itself is simulated (:mod:`selfosc_mav.design.ardusub_cascade`) and
its NISE minimised over the documented ranges (:func:`selfosc_mav.design.ardusub_search.population_search`),
starting from the polynomial-matching solution and ArduSub's defaults. The search runs the loops at
:data:`SEARCH_LOOP_HZ` and samples at :data:`SEARCH_SAMPLE_HZ` (four times fewer steps: the ranking hardly
changes); the best sets are then simulated again at the firmware's rate, and that NISE is the prediction.

What remains (said in the mapping's notes): the prediction is only as good as the identified plant and thruster
map; a bias δ is assumed constant and held by the integrator from the start; the firmware's parameters the
mapping does not write are taken at their defaults (:class:`~selfosc_mav.design.ardusub_cascade.FirmwareSettings`).
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.axes import Axis
from selfosc_mav.design.ardusub_cascade import FirmwareSettings, simulated_nise_many, verification_plan
from selfosc_mav.design.ardusub_gains import Gains
from selfosc_mav.design.ardusub_search import PASSES, SearchVar, population_steps
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel

FloatArray = NDArray[np.float64]

__all__ = [
    "SCREEN_PASSES", "SEARCH_LOOP_HZ", "SEARCH_SAMPLE_HZ", "NiseRequest", "SimulatedChoice", "choose_by_simulation",
    "run_steps", "simulation_steps",
]

#: The search's loop rate [Hz] (the firmware's 400 Hz for the prediction) and its telemetry rate [Hz].
SEARCH_LOOP_HZ = 200.0
SEARCH_SAMPLE_HZ = 50.0
#: The telemetry rate the verification samples at [Hz] (the bundled profiles' ``telemetry_rate_hz``).
VERIFY_SAMPLE_HZ = 100.0
#: Floor of the heading angle gain ATC_ANG_YAW_P as a multiple of ω0 [1/s per rad/s]. The step the search
#: minimises is followed mostly through the input shaping's rate feed-forward (ATC_INPUT_TC), which a load
#: disturbance (a tether, a current) never passes through: only the angle loop brings the heading back, at about
#: ATC_ANG_YAW_P rad/s. Unbounded, the search chose 0.05 on FALCON (a 20 s heading recovery behind a 1.2 %
#: step NISE); held to at least half the model function's bandwidth the hold stays a hold.
ANGLE_P_FLOOR_PER_OMEGA0 = 0.5
#: A cheaper search (about a third of the gain sets of :data:`~selfosc_mav.design.ardusub_search.PASSES`) that
#: ranks the ω0 candidates; the chosen ω0 then gets the full search.
SCREEN_PASSES: tuple[tuple[int, float], ...] = ((48, 1.0), (32, 0.1), (24, 0.03))


T = TypeVar("T")


@dataclass(frozen=True)
class NiseRequest:
    """The simulated verification NISEs a search step asks for (:func:`simulated_nise_many`'s arguments)."""

    axis: Axis
    gains: list[Gains]
    plant: PlantModel
    actuator: ThrusterMap | None
    mf: ModelFunction
    settings: FirmwareSettings
    sample_hz: float

    def shares_simulation(self, other: NiseRequest) -> bool:
        """Whether both can be simulated at once: one axis, plant, map, firmware and rate (the sets and the model
        function may differ)."""
        return (self.axis, self.plant, self.actuator, self.settings, self.sample_hz) == (
            other.axis, other.plant, other.actuator, other.settings, other.sample_hz)  # fmt: skip


@dataclass(frozen=True)
class SimulatedChoice:
    """The gains the simulation chose and what it predicts for the verification step."""

    gains: Gains
    nise: float
    """Predicted NISE of ``gains`` (the firmware's loop rate)."""
    nise_start: float
    """Predicted NISE of the polynomial-matching solution the search started from."""
    nise_defaults: float
    """Predicted NISE of ArduSub's default gains on the same plant and step."""
    step: float
    """The verification step of ``gains`` [rad or m] (a depth step cut to the position-error clamp)."""
    window_s: float
    evaluated: int
    """Gain sets simulated."""


def choose_by_simulation(
    axis: Axis, vars_: tuple[SearchVar, ...], gains_of: Callable[[list[float]], Gains], start: Gains,
    defaults: Gains, plant: PlantModel, actuator: ThrusterMap | None, mf: ModelFunction,
    settings: FirmwareSettings | None = None, *, search: bool = True, passes: tuple[tuple[int, float], ...] = PASSES,
) -> SimulatedChoice:  # fmt: skip
    """The in-range gains whose simulated verification step is nearest the model function (module docstring).

    Parameters
    ----------
    axis : Axis
        The axis of ``start`` and ``defaults``.
    vars_ : tuple of SearchVar
        The searched gains (names of the gain set's fields) and their documented ranges.
    gains_of : callable
        Gains from values of the searched ones (the IMAX and unsearched gains fixed).
    start, defaults : YawGains or DepthGains
        The polynomial-matching solution and ArduSub's defaults: the search's starts, and the references the
        result is compared with.
    plant : PlantModel
        The identified plant in the map's force units.
    actuator : ThrusterMap or None
        The thruster map (None: linear).
    mf : ModelFunction
        The target step response.
    settings : FirmwareSettings, optional
        The firmware's other parameters.
    search : bool
        False: only predict ``start`` (and ``defaults``).
    passes : tuple of (population, spread)
        The population search's passes (:data:`~selfosc_mav.design.ardusub_search.PASSES`; the ω0 candidates
        of :func:`selfosc_mav.design.omega0.choose_by_cascade` are screened with :data:`SCREEN_PASSES`).
    """
    [choice] = run_steps([simulation_steps(axis, vars_, gains_of, start, defaults, plant, actuator, mf, settings,
                                           search=search, passes=passes)])  # fmt: skip
    return choice


def simulation_steps(
    axis: Axis, vars_: tuple[SearchVar, ...], gains_of: Callable[[list[float]], Gains], start: Gains,
    defaults: Gains, plant: PlantModel, actuator: ThrusterMap | None, mf: ModelFunction,
    settings: FirmwareSettings | None = None, *, search: bool = True, passes: tuple[tuple[int, float], ...] = PASSES,
) -> Generator[NiseRequest, FloatArray, SimulatedChoice]:  # fmt: skip
    """:func:`choose_by_simulation` as steps: yields each simulation it needs (:class:`NiseRequest`), is sent the
    NISEs, returns the choice (:func:`run_steps` runs several at once)."""
    settings = settings or FirmwareSettings()
    coarse = replace(settings, loop_hz=SEARCH_LOOP_HZ)
    vars_ = tuple(_with_floor(v, mf) for v in vars_)
    evaluated = 0
    candidates: list[Gains] = [start, defaults]
    if search:
        starts: Sequence[Sequence[float]] = [[_value(g, v) for v in vars_] for g in (start, defaults)]
        passes_run = population_steps(vars_, starts, gains_of, passes=passes)
        try:
            population = next(passes_run)
            while True:
                evaluated += len(population)
                costs = yield NiseRequest(axis, population, plant, actuator, mf, coarse, SEARCH_SAMPLE_HZ)
                population = passes_run.send(costs)
        except StopIteration as done:
            ranked, _ = done.value
        candidates += ranked
    fine = yield NiseRequest(axis, candidates, plant, actuator, mf, settings, VERIFY_SAMPLE_HZ)
    evaluated += len(candidates)
    # never the defaults themselves unless they are also a searched set: they are the reference, not a design
    pick = 0 if not search else 2 + int(np.argmin(fine[2:]))
    if search and fine[0] <= fine[pick]:
        pick = 0  # the polynomial-matching solution is as good: keep the exact one
    steps, window = verification_plan(axis, mf, [candidates[pick]], settings)
    return SimulatedChoice(gains=candidates[pick], nise=float(fine[pick]), nise_start=float(fine[0]),
                           nise_defaults=float(fine[1]), step=float(steps[0]), window_s=window,
                           evaluated=evaluated)  # fmt: skip


def run_steps(searches: Sequence[Generator[NiseRequest, FloatArray, T]]) -> list[T]:
    """Run step generators (:func:`simulation_steps`, and what is built on them) in lock-step, their results in
    order: each round, every pending request is answered, those that share a simulation
    (:meth:`NiseRequest.shares_simulation`) by one (:func:`simulated_nise_many`). The results are the ones each
    would give alone."""
    results: dict[int, T] = {}
    pending: dict[int, NiseRequest] = {}

    def advance(i: int, answer: FloatArray | None) -> None:
        try:
            pending[i] = searches[i].send(answer)  # type: ignore[arg-type]  # None starts a generator
        except StopIteration as done:
            pending.pop(i, None)
            results[i] = done.value

    for i in range(len(searches)):
        advance(i, None)
    while pending:
        order = sorted(pending)
        groups: list[list[int]] = []
        for i in order:
            group = next((g for g in groups if pending[g[0]].shares_simulation(pending[i])), None)
            if group is None:
                groups.append([i])
            else:
                group.append(i)
        answers: dict[int, FloatArray] = {}
        for group in groups:
            first = pending[group[0]]
            nises = simulated_nise_many(first.axis, [(pending[i].gains, pending[i].mf) for i in group], first.plant,
                                        first.actuator, settings=first.settings, sample_hz=first.sample_hz)  # fmt: skip
            answers.update(zip(group, nises, strict=True))
        for i in order:
            advance(i, answers[i])
    return [results[i] for i in range(len(searches))]


def _with_floor(var: SearchVar, mf: ModelFunction) -> SearchVar:
    """``var`` with the heading angle gain held to :data:`ANGLE_P_FLOOR_PER_OMEGA0` · ω0 (never above its range)."""
    if var.name != "ang_p":
        return var
    return replace(var, lo=min(max(var.lo, ANGLE_P_FLOOR_PER_OMEGA0 * mf.omega0_rad_s), var.hi))


def _value(gains: Gains, var: SearchVar) -> float:
    """The searched gain ``var`` of ``gains``, clipped into its range."""
    return min(max(float(getattr(gains, var.name)), var.lo), var.hi)
