"""The typed result spine: what each step of a tune produces, and the report that is their sum.

A result flows one way: a relay experiment's :class:`ExperimentSummary` → the :class:`Identification` (with
every :class:`Decision` of the policy and its reason) → the :class:`Design` → the dialect mapping → the
:class:`WriteOutcome` of the gain transaction → the :class:`Verification` → :class:`TuneResult`. The JSON
report is ``TuneResult.model_dump`` (its documented keys, README "The report"); the human summary, the plot
and the CLI are views of it (:mod:`selfosc_mav.report`).

Units: SI and radians; model parameters and gains in the vehicle's normalized command units (full stick = 1),
and in physical units (N, N·m) where the profile gives the full-scale force or moment (``scaled``).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, model_serializer
from pydantic_core.core_schema import SerializerFunctionWrapHandler

from selfosc_mav.axes import Axis
from selfosc_mav.design.ardusub import ArduSubMapping
from selfosc_mav.design.ipd import IPDDesign
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import DelaySource, Estimator, StopReason, Structure
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.echo_delay import EchoDelay
from selfosc_mav.ident.fit_choice import Parameters
from selfosc_mav.ident.input_gain import InputGain
from selfosc_mav.ident.model_select import ModelChoice
from selfosc_mav.ident.refine import RefinedFit

__all__ = [
    "Decision", "Design", "ExperimentSummary", "Identification", "ModelChoiceReport", "ModelParameters",
    "PhysicalGains", "RefinedEvidence", "Rule", "TuneResult", "Verification", "WriteOutcome",
]  # fmt: skip


class _Result(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ModelParameters(_Result):
    """α, k_lin (k_x), k_quad (k_xx), δ of eqs. (1), (2), (15)."""

    alpha: float
    k_lin: float
    k_quad: float
    delta: float

    @classmethod
    def of(cls, source: Parameters) -> ModelParameters:
        """The four parameters of estimates or a fit (anything with ``alpha``, ``k_lin``, ``k_quad``, ``delta``)."""
        return cls(alpha=source.alpha, k_lin=source.k_lin, k_quad=source.k_quad, delta=source.delta)

    def scaled(self, full_scale: float) -> ModelParameters:
        """The parameters in physical units: normalized command × full-scale force or moment [N or N·m]."""
        return ModelParameters(alpha=self.alpha * full_scale, k_lin=self.k_lin * full_scale,
                               k_quad=self.k_quad * full_scale, delta=self.delta * full_scale)

    def drag_clamped(self) -> ModelParameters:
        """The parameters with a negative drag estimate set to 0 (a design cannot use negative drag)."""
        return self.model_copy(update={"k_lin": max(self.k_lin, 0.0), "k_quad": max(self.k_quad, 0.0)})


class ExperimentSummary(_Result):
    """One relay experiment: its limit cycle, its estimates and the loop delay folded into them."""

    record: str | None
    hysteresis: float
    relay_amplitude: float
    amplitude: float
    frequency_rad_s: float
    t_high_s: float
    t_low_s: float
    periods_used: int
    steady: bool
    duration_s: float
    telemetry_rate_hz: float | None
    delay_s: float
    """Loop delay folded into ``estimates`` (describing function rotated by ωτ): sampling + transport [s]."""
    estimates: ModelParameters
    """Describing-function estimates (eqs. 3–6) with the delay correction."""
    estimates_std: ModelParameters | None = None
    delay_sampling_s: float | None = None
    """Mean lag of the relay switch behind the threshold crossing (half a sample interval on average) [s]."""
    delay_transport_s: float | None = None
    """Command-to-measurement transport delay: fitted by the refinement, or given by the user [s]."""
    delay_transport_std_s: float | None = None
    delay_source: DelaySource | None = None
    """Where ``delay_transport_s`` came from: the refinement's fit, the user, the override echo (no fit), none."""
    delay_echo: EchoDelay | None = None
    """Command-path delay from the override echo in RC_CHANNELS (sample stamp → command applied, vehicle time):
    ``delay_s`` ± ``std_s``, bracketed on average by ``lower_s``..``upper_s``, from ``switches`` switches. A lower
    bound of the whole loop's delay; it does not see measurement latency."""
    estimates_paper: ModelParameters | None = None
    """Describing-function estimates exactly as the paper's eqs. (3)–(6), no delay correction."""
    refined: dict[Structure, RefinedFit] | None = None
    """Output-error fits per structure (linear, nonlinear, affine): values, std, 95 % CI, residual."""
    periods_elapsed: float | None = None
    """Oscillation periods from the first relay switch to the end of the experiment."""
    stop_reason: StopReason | None = None


class Verification(_Result):
    """The closed-loop step on the new gains against the model function's step response."""

    step: float
    nise: float
    """Normalized integral-square error: ∫(y − y_m)² dt / ∫(1 − y_m)² dt on the normalized step."""
    passed: bool
    threshold: float
    duration_s: float
    reverted: bool = False
    baseline_nise: float | None = None
    """NISE of the same step on the gains the vehicle had before (measured only when the new gains missed the
    threshold without --revert-on-fail: the better of the two sets is kept)."""
    time_s: list[float] = []
    response: list[float] = []
    model_response: list[float] = []


# -- identification -------------------------------------------------------------------------------------------


class Rule(StrEnum):
    """The identification policy's rules, in the order they are applied (:mod:`selfosc_mav.policy`)."""

    PRIMARY_EXPERIMENT = "primary_experiment"
    ACTUATOR = "actuator"
    PAPER_RULE = "paper_rule"
    USER_STRUCTURE = "user_structure"
    REFINED_EVIDENCE = "refined_evidence"
    NO_QUADRATIC_DRAG = "no_quadratic_drag"
    ESTIMATOR = "estimator"
    REFINED_SANITY = "refined_sanity"
    NEGATIVE_DRAG_CLAMP = "negative_drag_clamp"


class Decision(_Result):
    """One rule of the identification policy: what it decided and why."""

    rule: Rule
    outcome: str
    """What the rule decided (a structure, an estimator, an experiment number, "kept")."""
    reason: str
    """Why, in words (with the numbers that decided it)."""
    note: str | None = None
    """The line the report's ``notes`` carry for this decision (None: nothing worth a note)."""


class RefinedEvidence(_Result):
    """RMS residuals of the refined structures per experiment, and the structure they point to."""

    rms_residual: dict[Structure, list[float]]
    rms_total: dict[Structure, float]
    affine_drag_shares: dict[str, float]
    """Share of the affine fit's drag at ẋ = X_m ω carried by ``k_lin`` and ``k_quad`` (empty: not both > 0)."""
    suggested: Structure
    primary: int
    affine_judged_on: Literal["joint", "primary"]


class ModelChoiceReport(_Result):
    """The report's ``model_choice``: the paper's two-experiment rule with the evidence that followed it.

    Serialized flat, as the report has always had it: the paper rule's keys, then ``refined_evidence`` and
    ``paper_choice`` (when the refined fits gave evidence) and ``input_gain`` (when it could be measured).
    """

    paper: ModelChoice | None = None
    """The paper's rule (§4) on the two experiments (None with one experiment)."""
    refined_evidence: RefinedEvidence | None = None
    paper_choice: Structure | None = None
    input_gain: InputGain | None = None

    @model_serializer(mode="wrap")
    def _flat(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data = handler(self)
        flat = dict(data.pop("paper") or {})
        flat.update({key: value for key, value in data.items() if value is not None})
        return flat


class Identification(_Result):
    """What the identification policy decided: the structure, the estimates the design uses, and why."""

    primary_experiment: int
    structure: Structure
    model_choice: ModelChoiceReport
    estimator: Estimator
    identified: ModelParameters
    identified_df: ModelParameters
    identified_refined: ModelParameters | None = None
    identified_refined_std: ModelParameters | None = None
    decisions: list[Decision] = []
    actuator: ThrusterMap | None = None
    """The thruster map the plant is expressed through (:mod:`selfosc_mav.ident.map_fit`): when it is not linear,
    ``identified`` and its siblings are in its force units (full forward command = 1), not in command units.
    None: no map (command units, the paper's linear actuator)."""

    @property
    def physical_caveat(self) -> str | None:
        """Why a full scale would not make the estimates physical (None: it would).

        Force units times the full-command force are newtons (or N·m) when the map is linear or its shape is
        known (declared by the profile, or a measured exponent that is one of the physical thrust laws). A
        map that failed to apply leaves command units at the relay amplitude, which a full scale does not make
        physical.
        """
        m = self.actuator
        if m is None:
            if any(d.rule == Rule.ACTUATOR and d.outcome == "not applied" for d in self.decisions):
                return ("no physical units: the thruster map could not be applied, so the estimates are in "
                        "command units at the relay amplitude")
            return None
        if m.linear or m.source == "profile" or m.exponent in (1.0, 2.0):
            return None
        return (f"no physical units: the thrust exponent p {m.exponent:.2f} is a two-amplitude measurement, "
                "not a known curve; the full-command force it extrapolates to is uncertain")

    @property
    def notes(self) -> list[str]:
        """The decisions worth a line in the report, in the order they were taken."""
        return [d.note for d in self.decisions if d.note is not None]


# -- design, write, the whole run ------------------------------------------------------------------------------


class PhysicalGains(_Result):
    """The I-PD gains in physical units (gain × full-scale force or moment)."""

    KI: float
    KP: float
    KD: float
    KD_star: float
    k_nl: float


class Design(BaseModel):
    """The I-PD design (eqs. 10–14, with its stability check) and the model function it follows."""

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)

    ipd: IPDDesign
    model_function: ModelFunction

    def physical(self, full_scale: float) -> PhysicalGains:
        """The gains in physical units: gain × full-scale force or moment."""
        d = self.ipd
        return PhysicalGains(KI=d.KI * full_scale, KP=d.KP * full_scale, KD=d.KD * full_scale,
                             KD_star=d.KD_star * full_scale, k_nl=d.k_nl * full_scale)


class WriteOutcome(_Result):
    """What the gain transaction did to the vehicle's parameters (:mod:`selfosc_mav.transaction`)."""

    planned: dict[str, float] = {}
    written: bool = False
    params_written: dict[str, float] = {}
    readback: dict[str, float] = {}
    verified: bool = False
    """Whether the read-back equals what was written (float32 precision)."""
    backup: str | None = None
    tuned_params_file: str | None = None


class TuneResult(_Result):
    """The whole run: the JSON report of ``tune-yaw`` / ``tune-depth`` / ``analyze`` is its ``model_dump``."""

    format: Literal["selfosc-mav-report/1"] = "selfosc-mav-report/1"
    axis: Axis
    vehicle: str
    started_utc: str
    experiments: list[ExperimentSummary]
    primary_experiment: int
    model: Structure
    model_choice: ModelChoiceReport
    identified: ModelParameters
    """What the design used: the refined estimates (default) or the describing-function ones (estimator)."""
    identified_physical: ModelParameters | None = None
    estimator: Estimator = Estimator.DF
    identified_df: ModelParameters | None = None
    """Describing-function estimates (delay-corrected) of the chosen structure."""
    identified_refined: ModelParameters | None = None
    """Output-error estimates of the chosen structure (joint fit of both experiments for the affine one)."""
    identified_refined_std: ModelParameters | None = None
    identified_df_physical: ModelParameters | None = None
    identified_refined_physical: ModelParameters | None = None
    full_scale: float | None = None
    actuator: ThrusterMap | None = None
    """The thruster map of the identification (``Identification.actuator``): the force units of ``identified``."""
    design: IPDDesign
    design_physical: PhysicalGains | None = None
    dialect: str
    dialect_mapping: ArduSubMapping | None = None
    """ArduSub dialects: the cascade mapping (selfosc_mav.design.ardusub.ArduSubMapping)."""
    params_written: dict[str, float] = {}
    params_planned: dict[str, float] = {}
    written: bool = False
    verified: bool = False
    readback: dict[str, float] = {}
    backup: str | None = None
    tuned_params_file: str | None = None
    verification: Verification | None = None
    notes: list[str] = []
    decisions: list[Decision] = []
    """The identification policy's decisions in the order its rules ran, each with its reason (those worth a
    line are also in ``notes``)."""

    @classmethod
    def assemble(cls, *, axis: Axis, vehicle: str, started_utc: str, experiments: list[ExperimentSummary],
                 identification: Identification, design: Design, dialect: str, full_scale: float | None,
                 mapping: ArduSubMapping | None = None, write: WriteOutcome | None = None,
                 verification: Verification | None = None, notes: list[str] | None = None) -> TuneResult:
        """The report of a run from its steps' results; ``notes`` follow the identification's own."""
        ident = identification
        write = write or WriteOutcome()
        result = cls(
            axis=axis, vehicle=vehicle, started_utc=started_utc, experiments=experiments,
            primary_experiment=ident.primary_experiment, model=ident.structure, model_choice=ident.model_choice,
            identified=ident.identified, estimator=ident.estimator, identified_df=ident.identified_df,
            identified_refined=ident.identified_refined, identified_refined_std=ident.identified_refined_std,
            design=design.ipd, dialect=dialect, dialect_mapping=mapping,
            params_written=write.params_written, params_planned=write.planned, written=write.written,
            verified=write.verified, readback=write.readback, backup=write.backup,
            tuned_params_file=write.tuned_params_file, verification=verification,
            notes=ident.notes + list(notes or []), decisions=ident.decisions, actuator=ident.actuator,
        )  # fmt: skip
        caveat = ident.physical_caveat
        if full_scale is not None and caveat is not None:
            result.full_scale = full_scale
            result.notes.append(caveat)
        elif full_scale is not None:
            result.full_scale = full_scale
            result.identified_physical = ident.identified.scaled(full_scale)
            result.identified_df_physical = ident.identified_df.scaled(full_scale)
            if ident.identified_refined is not None:
                result.identified_refined_physical = ident.identified_refined.scaled(full_scale)
            result.design_physical = design.physical(full_scale)
        return result
