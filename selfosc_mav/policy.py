"""The identification policy: from analysed experiments to the structure and estimates a design uses.

Pure: numbers in, an :class:`~selfosc_mav.results.Identification` out (no clock, no link, no files). One
ordered list of rules (:data:`RULES`), each taking the state the earlier ones left and recording a
:class:`~selfosc_mav.results.Decision` with its reason:

1. the primary experiment: X_m/x_a closest to 1.5 (paper §4.1);
2. the thruster map (:mod:`selfosc_mav.ident.map_fit`): the exponent measured from the relay amplitudes, the
   profile's declared curve, or linear; with a non-linear map every experiment's estimates and fits are taken
   into the map's force units (:mod:`selfosc_mav.ident.force_units`), where all experiments describe one plant,
   and everything after this rule works in them;
3. the paper's two-experiment structure rule (§4): the drag that changes less between the experiments;
4. a structure the user set;
5. the refined evidence: the output-error fits' residuals, or the affine model (15) when both of its drag
   terms matter and are well determined (judged on the joint fit of all experiments, in force units);
6. no quadratic drag found: a quadratic model cannot be designed for (eq. 12), so the linear one is used;
7. the estimator: the refined estimates unless there is no refined fit;
8. the evidence on the refined fit (:mod:`selfosc_mav.ident.fit_choice`): converged, determined, causal, not
   contradicted by a better-fitting structure or the other experiment, and reproducing the recorded
   oscillation better than the describing function simulated on equal terms; else the describing function;
9. a negative drag estimate is set to 0 for the design.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from selfosc_mav.enums import DelaySource, Estimator, Structure
from selfosc_mav.errors import ConfigError, IdentificationError
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.fit_choice import choose_fit
from selfosc_mav.ident.force_units import ForceUnitRecord, MappedRecord
from selfosc_mav.ident.map_fit import choose_map, measure_exponent, measured_biases
from selfosc_mav.ident.model_select import ModelChoice, choose_model, choose_primary
from selfosc_mav.ident.refine import RefinedFit, refine
from selfosc_mav.results import Decision, Identification, ModelChoiceReport, ModelParameters, RefinedEvidence, Rule

#: The affine model (15) is preferred by the refined evidence only if each drag term carries at least this
#: fraction of the drag at the oscillation's velocity amplitude (and is determined to better than 3 σ).
STRUCTURE_EVIDENCE_SHARE = 0.05

StructureRequest = Structure | str
"""A structure the user asked for, or ``"auto"`` (the rules decide)."""


class AnalyzedRecord(MappedRecord, Protocol):
    """What the policy reads of one analysed experiment (:class:`selfosc_mav.analysis.AnalyzedExperiment`):
    what the fit choice and the force-unit view read (:class:`~selfosc_mav.ident.force_units.MappedRecord`)."""


class DeclaringRecord(AnalyzedRecord, Protocol):
    """An analysed experiment that also carries the profile's declared thruster curve."""

    @property
    def declared_map(self) -> ThrusterMap | None: ...


def fit_parameters(fit: RefinedFit) -> tuple[ModelParameters, ModelParameters]:
    """A refined fit's values and their standard deviations."""
    values = ModelParameters.of(fit)
    std = ModelParameters(alpha=fit.std.alpha, k_lin=fit.std.k_lin, k_quad=fit.std.k_quad, delta=fit.std.delta)
    return values, std


@dataclass
class _Candidate:
    """The estimates of one structure: describing function, refined fit, and which of them is chosen."""

    df: ModelParameters
    fit: RefinedFit | None
    estimator: Estimator
    estimator_reason: str
    evidence: str = "not applicable"
    """Why the refined fit is trusted or not (:func:`selfosc_mav.ident.fit_choice.choose_fit`), with the numbers."""
    trusted: bool = True

    @property
    def chosen(self) -> ModelParameters:
        if self.estimator is Estimator.REFINED and self.fit is not None:
            return fit_parameters(self.fit)[0]
        return self.df


@dataclass
class _State:
    """What the rules have decided so far."""

    experiments: Sequence[AnalyzedRecord]
    requested_structure: StructureRequest
    requested_estimator: Estimator
    primary_index: int = 0
    choice: ModelChoice | None = None
    joint_affine: RefinedFit | None = None
    structure: Structure = Structure.LINEAR
    paper_structure: Structure = Structure.LINEAR
    model_choice: ModelChoiceReport = field(default_factory=ModelChoiceReport)
    evidence: RefinedEvidence | None = None
    candidate: _Candidate | None = None
    identified: ModelParameters | None = None
    actuator: ThrusterMap | None = None
    declared: ThrusterMap | None = None

    @property
    def primary(self) -> AnalyzedRecord:
        return self.experiments[self.primary_index]

    @property
    def auto(self) -> bool:
        return self.requested_structure == "auto"

    def candidate_for(self, structure: Structure) -> _Candidate:
        """The describing-function and refined estimates of ``structure`` and the estimator rule on them."""
        est = self.primary.estimates
        if structure is Structure.AFFINE:
            if self.choice is None or self.choice.affine is None:
                raise ConfigError("the affine model (15) needs two experiments")
            a = self.choice.affine
            df = ModelParameters(alpha=a.alpha, k_lin=a.k_lin, k_quad=a.k_quad, delta=est.delta)
            fit = self.joint_affine if self.joint_affine is not None else self.primary.refined.get(structure)
        else:
            df = ModelParameters.of(est)
            fit = self.primary.refined.get(structure)
        if self.requested_estimator is Estimator.DF:
            return _Candidate(df, fit, Estimator.DF, "the describing function, as asked (--estimator df)")
        if fit is None:
            return _Candidate(df, fit, Estimator.DF, "output-error refinement unavailable: the describing-function "
                                                     "estimates are used")
        choice = choose_fit(self.experiments, self.primary_index, structure, df, fit)
        if choice.estimator is Estimator.REFINED and choice.fit is not None:
            return _Candidate(df, choice.fit, Estimator.REFINED,
                              "the output-error refinement of the recorded oscillation", choice.reason)
        return _Candidate(df, fit, Estimator.DF, "the output-error refinement of the recorded oscillation",
                          choice.reason, trusted=False)


# -- the rules, in order ---------------------------------------------------------------------------------------


def _primary_experiment(s: _State) -> Decision:
    if len(s.experiments) < 2:
        return Decision(rule=Rule.PRIMARY_EXPERIMENT, outcome="0", reason="one experiment only")
    s.primary_index = choose_primary([(e.cycle.amplitude, e.hysteresis) for e in s.experiments])
    ratio = s.primary.cycle.amplitude / s.primary.hysteresis if s.primary.hysteresis else float("nan")
    return Decision(rule=Rule.PRIMARY_EXPERIMENT, outcome=str(s.primary_index),
                    reason=f"X_m/x_a {ratio:.3g} is the closest to 1.5 (paper §4.1)")


def _paper_rule(s: _State) -> Decision:
    if len(s.experiments) < 2:
        s.structure = s.paper_structure = Structure.LINEAR
        note = "one experiment only: linear model assumed (paper §4: the second experiment decides)"
        return Decision(rule=Rule.PAPER_RULE, outcome=s.structure, reason=note, note=note)
    secondary = s.experiments[1 if s.primary_index == 0 else 0]
    s.choice = choose_model(s.primary.estimates, secondary.estimates)
    s.model_choice.paper = s.choice
    s.structure = s.paper_structure = Structure(s.choice.structure)
    return Decision(rule=Rule.PAPER_RULE, outcome=s.structure,
                    reason=f"relative drag changes between the experiments: k_lin {s.choice.k_lin_change:+.1%}, "
                           f"k_quad {s.choice.k_quad_change:+.1%} (paper §4: the one that changes less)")


def _user_structure(s: _State) -> Decision:
    if s.auto:
        return Decision(rule=Rule.USER_STRUCTURE, outcome="auto", reason="the rules decide (--structure auto)")
    s.structure = Structure(s.requested_structure)
    note = f"model structure set to {s.structure} by the user"
    return Decision(rule=Rule.USER_STRUCTURE, outcome=s.structure, reason=note, note=note)


def _refined_evidence(s: _State) -> Decision:
    failure = None
    if len(s.experiments) > 1:
        s.joint_affine, failure = _joint_affine(s.primary, s.experiments)
    s.evidence = refined_evidence(s.experiments, s.primary_index, s.joint_affine)
    decision = _weigh_refined_evidence(s)
    if failure is not None:  # not a report note (it never was), but the log says it
        return decision.model_copy(update={"reason": f"{failure}; {decision.reason}"})
    return decision


def _weigh_refined_evidence(s: _State) -> Decision:
    if s.evidence is None:
        return Decision(rule=Rule.REFINED_EVIDENCE, outcome=s.structure,
                        reason="no refined fit of every structure for every experiment")
    s.model_choice.refined_evidence, s.model_choice.paper_choice = s.evidence, s.paper_structure
    suggested = s.evidence.suggested
    if not s.auto:
        return Decision(rule=Rule.REFINED_EVIDENCE, outcome=s.structure,
                        reason=f"not applied (suggests {suggested}): the user set the structure")
    if s.requested_estimator is not Estimator.REFINED:
        return Decision(rule=Rule.REFINED_EVIDENCE, outcome=s.structure,
                        reason=f"not applied (suggests {suggested}): --estimator df keeps the paper's choice")
    if suggested == s.paper_structure:
        return Decision(rule=Rule.REFINED_EVIDENCE, outcome=s.structure, reason="agrees with the paper's rule")
    if suggested is Structure.AFFINE and (s.choice is None or s.choice.affine is None):
        return Decision(rule=Rule.REFINED_EVIDENCE, outcome=s.structure,
                        reason="suggests affine, but the two experiments give no affine model (15)")
    s.structure = suggested
    note = (f"structure {s.structure}: the refined fits' residuals (paper's two-experiment rule: "
            f"{s.paper_structure}); --estimator df keeps the paper's choice")
    return Decision(rule=Rule.REFINED_EVIDENCE, outcome=s.structure, reason=note, note=note)


def _actuator(s: _State) -> Decision:
    gain = measure_exponent(s.experiments)
    s.model_choice.input_gain = gain
    bias_varied = any(fit.varying_bias for e in s.experiments for fit in e.refined.values())
    thrusters, why = choose_map(gain, s.declared, measured_biases(s.experiments), bias_varied=bias_varied)
    if thrusters.linear:
        s.actuator = thrusters
        return Decision(rule=Rule.ACTUATOR, outcome="linear", reason=why)
    try:
        s.experiments = [ForceUnitRecord(e, thrusters) for e in s.experiments]
    except ValueError as exc:
        s.actuator = None
        note = f"thruster map not used ({exc}): the plant stays in command units"
        return Decision(rule=Rule.ACTUATOR, outcome="not applied", reason=f"{why}; {note}", note=note)
    s.actuator = thrusters
    note = (f"thruster map {thrusters.source}: {why}; the plant is in its force units (full forward "
            "command = 1)")
    return Decision(rule=Rule.ACTUATOR, outcome=f"p {thrusters.exponent:.3g}", reason=note, note=note)


def _no_quadratic_drag(s: _State) -> Decision:
    s.candidate = s.candidate_for(s.structure)
    k_quad = s.candidate.chosen.k_quad
    if s.structure is Structure.LINEAR or k_quad > 0.0:
        return Decision(rule=Rule.NO_QUADRATIC_DRAG, outcome=s.structure, reason=f"k_quad {k_quad:.3g}")
    # a quadratic model without quadratic drag cannot be designed for (eq. 12)
    if not s.auto:
        raise ConfigError(f"--structure {s.structure}: the fit found no quadratic drag (k_quad {k_quad:.3g}); use "
                          "--structure linear or auto")
    note = f"the {s.structure} fit found no quadratic drag (k_quad {k_quad:.3g}): linear model used"
    s.structure = Structure.LINEAR
    s.candidate = s.candidate_for(s.structure)
    return Decision(rule=Rule.NO_QUADRATIC_DRAG, outcome=s.structure, reason=note, note=note)


def _estimator(s: _State) -> Decision:
    c = s.candidate
    assert c is not None
    if s.requested_estimator is Estimator.REFINED and c.fit is None:
        return Decision(rule=Rule.ESTIMATOR, outcome=Estimator.DF, reason=c.estimator_reason,
                        note=c.estimator_reason)
    return Decision(rule=Rule.ESTIMATOR, outcome=s.requested_estimator, reason=c.estimator_reason)


#: The note of a refined fit that kept a slowly varying bias δ(t) (:mod:`selfosc_mav.ident.bias`).
VARYING_BIAS_NOTE = (
    "the bias drifted during the experiments (a current): the refinement fitted a slowly varying δ(t) with the "
    "plant, kept by evidence over a constant δ, and δ is its mean; the describing function's estimates are "
    "biased by it. Repeat in calmer water to confirm, or with a larger relay amplitude"
)


def _refined_sanity(s: _State) -> Decision:
    c = s.candidate
    assert c is not None
    if not c.trusted:
        return Decision(rule=Rule.REFINED_SANITY, outcome=c.estimator, reason=c.evidence, note=c.evidence)
    if c.estimator is Estimator.REFINED and c.fit is not None and c.fit.varying_bias:
        # issue 13: the user is told that the water moved, and what the estimates rest on
        note = (f"{c.evidence}; {VARYING_BIAS_NOTE}")
        return Decision(rule=Rule.REFINED_SANITY, outcome=c.estimator, reason=note, note=note)
    return Decision(rule=Rule.REFINED_SANITY, outcome=c.estimator, reason=c.evidence)


def _negative_drag_clamp(s: _State) -> Decision:
    assert s.candidate is not None
    chosen = s.candidate.chosen
    if chosen.k_lin < 0.0 or chosen.k_quad < 0.0:
        s.identified = chosen.drag_clamped()
        note = "a negative drag estimate was set to 0 for the design"
        return Decision(rule=Rule.NEGATIVE_DRAG_CLAMP, outcome="clamped", reason=note, note=note)
    s.identified = chosen
    return Decision(rule=Rule.NEGATIVE_DRAG_CLAMP, outcome="kept", reason="no negative drag estimate")


RULES: tuple[Callable[[_State], Decision], ...] = (
    _primary_experiment, _actuator, _paper_rule, _user_structure, _refined_evidence, _no_quadratic_drag,
    _estimator, _refined_sanity, _negative_drag_clamp,
)
"""The policy, in the order it is applied."""


def identify(experiments: Sequence[DeclaringRecord], structure: StructureRequest = "auto",
             estimator: Estimator = Estimator.REFINED) -> Identification:
    """Apply :data:`RULES` to ``experiments``: the structure (paper §4 and what follows it) and the estimates.

    ``structure``: ``"auto"`` or the structure the user set; ``estimator``: the estimates the user asked for.
    ConfigError without experiments, for the affine model with one experiment, or for a user's quadratic
    structure when no quadratic drag was found.
    """
    if not experiments:
        raise ConfigError("no experiments to identify from")
    state = _State(experiments, structure, Estimator(estimator))
    state.declared = next((e.declared_map for e in experiments if e.declared_map is not None), None)
    decisions = [rule(state) for rule in RULES]
    c, identified = state.candidate, state.identified
    assert c is not None and identified is not None
    refined, refined_std = fit_parameters(c.fit) if c.fit is not None else (None, None)
    thrusters = state.actuator
    if thrusters is not None and c.estimator is Estimator.REFINED and c.fit is not None and c.fit.lag_s > 0.0:
        thrusters = thrusters.model_copy(update={"lag_s": c.fit.lag_s})  # the spin-up lag the fit found
    return Identification(
        primary_experiment=state.primary_index, structure=state.structure, model_choice=state.model_choice,
        estimator=c.estimator, identified=identified, identified_df=c.df, identified_refined=refined,
        identified_refined_std=refined_std, decisions=decisions, actuator=thrusters,
    )  # fmt: skip


# -- the evidence the rules weigh ------------------------------------------------------------------------------


def _joint_affine(primary: AnalyzedRecord,
                  experiments: Sequence[AnalyzedRecord]) -> tuple[RefinedFit | None, str | None]:
    """The affine fit of all experiments together, started from the primary's (its fit if the joint one fails),
    and why the joint fit failed (None if it did not)."""
    start = primary.refined.get(Structure.AFFINE)
    if start is None:
        return None, None
    try:
        return refine(
            [e.segment() for e in experiments], structure="affine", alpha=start.alpha,
            k_lin=start.k_lin, k_quad=start.k_quad, delta=start.delta, delay_s=start.delay_s, staged=False,
            lag_s=start.lag_s,
            known_delay_s=primary.delay_transport_s if primary.delay_source == DelaySource.GIVEN else 0.0,
        ), None  # fmt: skip
    except IdentificationError as exc:
        return start, f"joint affine refinement failed ({exc}); the primary experiment's is used"


def refined_evidence(experiments: Sequence[AnalyzedRecord], primary_index: int,
                     joint_affine: RefinedFit | None = None) -> RefinedEvidence | None:
    """RMS residuals of the three refined structures per experiment, and the structure they point to.

    Of the single-drag structures (1) and (2) the one with the smaller residual over all experiments; the
    affine model (15) instead if both of its drag terms are positive, matter (STRUCTURE_EVIDENCE_SHARE of the
    drag at ẋ = X_m ω of the primary experiment) and are significant (relative std below 1/3).

    The affine terms are judged from ``joint_affine``, the fit of all experiments together, when given: one
    limit cycle has a single velocity amplitude, along which k_x ẋ and k_xx |ẋ|ẋ are nearly collinear, so
    under noise a single experiment's affine fit tends to put all the drag into one term (a 0.3% linear
    share on a BlueROV2 heave run whose truth has 29%); two amplitudes separate them (paper §4).
    None when some experiment has no refined fit.
    """
    if not all(e.refined for e in experiments):
        return None
    names = [n for n in Structure if all(n in e.refined for e in experiments)]
    singles = [n for n in names if n is not Structure.AFFINE]
    if not singles:
        return None
    rms = {n: [e.refined[n].rms_residual for e in experiments] for n in names}
    total = {n: float(np.sqrt(np.mean(np.square(v)))) for n, v in rms.items()}
    suggested: Structure = min(singles, key=lambda n: total[n])
    shares: dict[str, float] = {}
    primary = experiments[primary_index]
    fit = joint_affine if joint_affine is not None else primary.refined.get(Structure.AFFINE)
    if fit is not None:
        speed = primary.cycle.amplitude * primary.cycle.omega_rad_s
        lin, quad = fit.k_lin * speed, fit.k_quad * speed * speed
        if lin > 0.0 and quad > 0.0:
            shares = {"k_lin": lin / (lin + quad), "k_quad": quad / (lin + quad)}
            # both terms matter and both are well determined (more than 3 standard deviations from 0)
            if (min(shares.values()) >= STRUCTURE_EVIDENCE_SHARE
                    and max(fit.relative_std("k_lin"), fit.relative_std("k_quad")) < 1.0 / 3.0):
                suggested = Structure.AFFINE
    return RefinedEvidence(rms_residual=rms, rms_total=total, affine_drag_shares=shares, suggested=suggested,
                           primary=primary_index, affine_judged_on="joint" if joint_affine is not None else "primary")
