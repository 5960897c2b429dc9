"""Which estimates of one structure a design uses: the output-error fit or the describing function, by evidence.

Pure (no I/O, clock or logging), like the rest of :mod:`selfosc_mav.ident`; used by :mod:`selfosc_mav.policy`.
The refined (output-error) fit is used unless the evidence says it is wrong, checked in this order:

1. it converged (the optimizer's own verdict);
2. its parameters are determined: α and the structure's drag each more than 3 standard deviations from 0;
3. it is causal: a fitted delay τ more than 3 σ and 10 ms below 0 means the response would precede its command, a
   lag/delay trade gone wrong (a spurious lag), not a plant;
4. no other structure contradicts it: when a single-drag structure fits the same record better (by
   :data:`STRUCTURE_MARGIN`), the α of
   a worse-fitting structure must agree with it to :data:`ALPHA_AGREEMENT` (an α that only a wrong drag
   law needs, e.g. a linear fit of u|u| thrust with quadratic drag on a BlueROV2 heave, is not trusted);
5. it reproduces the recorded oscillation better than the describing function: both parameter sets are
   simulated by the refinement's forward model on the same record, each with only its initial state fitted
   (equal terms; the stored residual of the fit is not taken on trust), and the DF's output error must
   exceed the refined fit's;
6. the experiments agree: with two experiments at the same relay amplitude (same thrust per unit command)
   the plant is the same, so when the two refined fits' α differ by more than :data:`ALPHA_AGREEMENT` the
   one with the smaller relative residual (and no more actuator lag) is used (a disturbed record, e.g.
   ArduSub yaw_default_sr exp 1, gives α −60 % with 2.7× the other's relative residual).

The describing function's α (paper §3.3, |p_α| < 0.1) is reported beside the refined one as one input; its
distance alone decides nothing (on ArduSub yaw the DF's α is +40 % off the truth and the refined fit within
10 %, traces README "Identification against the simulator's truth").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.optimize import least_squares

from selfosc_mav.enums import Estimator, Structure
from selfosc_mav.errors import IdentificationError
from selfosc_mav.ident.bias import drifting_output_error
from selfosc_mav.ident.forward_model import simulate_response
from selfosc_mav.ident.refine import RecordSegment, RefinedFit
from selfosc_mav.ident.segment import prepare_segment

#: Two estimates of the same α agree if within this fraction (the DF's own α error is about 10 %,
#: paper §3.3; the refined fits of the five clean ArduSub yaw runs spread by ±10 % about the truth).
ALPHA_AGREEMENT = 0.15
#: A parameter is determined if its estimate is more than this many standard deviations from 0 ...
DETERMINED_SIGMA = 3.0
#: ... and a fitted delay τ below −this many σ and below −ACAUSAL_MIN_S is acausal (a noise-free FakeLink fit
#: ends at τ −8 µs ± 0.2 µs, an ArduSub heave fit with a spurious 0.26–0.31 s lag at −42 to −75 ms).
ACAUSAL_SIGMA = 3.0
ACAUSAL_MIN_S = 0.01
#: Another structure "explains the record better" if its RMS residual is at least this fraction lower (the linear
#: and nonlinear fits of one ArduSub yaw limit cycle differ by < 1 %; of a heave one, where the quadratic drag
#: and u|u| thrust make the linear model wrong, by 11 % in the 4 Hz run depth_default_mpx4).
STRUCTURE_MARGIN = 0.05
#: Relay amplitudes equal to this fraction count as the same input (same thrust per unit command).
SAME_INPUT = 0.02


class Parameters(Protocol):
    """Model parameters (:class:`selfosc_mav.results.ModelParameters`, a :class:`RefinedFit`)."""

    @property
    def alpha(self) -> float: ...
    @property
    def k_lin(self) -> float: ...
    @property
    def k_quad(self) -> float: ...
    @property
    def delta(self) -> float: ...


@dataclass(frozen=True)
class _Values:
    alpha: float
    k_lin: float
    k_quad: float
    delta: float


class FitRecord(Protocol):
    """What the choice reads of one analysed experiment (:class:`selfosc_mav.analysis.AnalyzedExperiment`)."""

    @property
    def refined(self) -> Mapping[str, RefinedFit]: ...
    @property
    def delay_s(self) -> float: ...
    @property
    def delay_sampling_s(self) -> float: ...
    @property
    def relay_amplitude(self) -> float: ...
    def segment(self) -> RecordSegment: ...


@dataclass(frozen=True)
class FitChoice:
    """The estimator for one structure, the fit it uses (None: the DF) and why, with the numbers."""

    estimator: Estimator
    fit: RefinedFit | None
    reason: str
    experiment: int
    """The experiment whose refined fit is used (the primary unless rule 6 moved to the other one)."""


def output_error(segment: RecordSegment, p: Parameters, delay_s: float, lag_s: float = 0.0, *,
                 varying_bias: bool = False) -> float:
    """RMS of measured − simulated position for fixed parameters, the initial state (x₀, ẋ₀) fitted [units of x].

    Parameters
    ----------
    segment : RecordSegment
        The record; its command drives the forward model (:func:`~selfosc_mav.ident.forward_model.simulate_response`).
    p : Parameters
        α, k_x, k_xx, δ (normalized command units per unit of x and its derivatives).
    delay_s, lag_s : float
        Transport delay τ and actuator lag T_a [s].
    varying_bias : bool
        Fit δ(t) too even where the record is too short for the drift test (the refined fit compared kept one).
    """
    prepared = prepare_segment(segment)
    y = prepared.y
    big = 1e3 * max(float(np.ptp(y)), 1e-9)

    def residual(theta: np.ndarray) -> np.ndarray:
        sim = simulate_response(segment, alpha=p.alpha, k_lin=p.k_lin, k_quad=p.k_quad, delta=p.delta,
                                delay_s=delay_s, x0=float(theta[0]), v0=float(theta[1]), lag_s=lag_s)
        r = sim - y
        return np.where(np.isfinite(r), np.clip(r, -big, big), big)

    if p.alpha <= 0.0:
        raise IdentificationError(f"α {p.alpha:.4g} ≤ 0 cannot be simulated")
    # on a drifting record both candidates are swamped by the drift under a constant δ: compare them with δ(t)
    # fitted too (None on a stationary record, where the constant-δ error below holds)
    drifting = drifting_output_error(segment, p.alpha, p.k_lin, p.k_quad, p.delta, delay_s, lag_s,
                                     varying=varying_bias)
    if drifting is not None:
        return drifting
    result = least_squares(residual, [prepared.x0, prepared.v0], max_nfev=60, x_scale="jac")
    return float(np.sqrt(np.mean(np.square(result.fun))))


def df_parameters(df: Parameters, structure: Structure) -> Parameters:
    """The describing-function estimates as the structure has them (the drag term it lacks is 0)."""
    k_lin = 0.0 if structure is Structure.NONLINEAR else df.k_lin
    k_quad = 0.0 if structure is Structure.LINEAR else df.k_quad
    return _Values(alpha=df.alpha, k_lin=k_lin, k_quad=k_quad, delta=df.delta)


def _drag_names(structure: Structure) -> tuple[str, ...]:
    return {Structure.LINEAR: ("k_lin",), Structure.NONLINEAR: ("k_quad",)}.get(structure, ("k_lin", "k_quad"))


def _flaw(fit: RefinedFit, structure: Structure, others: Mapping[str, RefinedFit]) -> str | None:
    """Why a fit is not trusted on its own record (rules 1–4), None if nothing says so."""
    if not fit.success:
        return f"the refinement did not converge ({fit.message or 'no message'})"
    if not fit.alpha > 0.0:
        return f"the refined α {fit.alpha:.4g} is not positive"
    for name in ("alpha", *_drag_names(structure)):
        if not fit.relative_std(name) < 1.0 / DETERMINED_SIGMA:
            return (f"the refined {name} {fit.value(name):.4g} ± {fit.std.of(name):.2g} is not determined "
                    f"(less than {DETERMINED_SIGMA:g} σ from 0)")
    if fit.fitted_delay and fit.delay_s < -max(ACAUSAL_SIGMA * fit.std.delay_s, ACAUSAL_MIN_S):
        return (f"the refined delay τ {fit.delay_s * 1e3:.1f} ± {fit.std.delay_s * 1e3:.1f} ms is acausal "
                f"(lag T_a {fit.lag_s * 1e3:.0f} ms traded against it): a spurious lag")
    for name, other in others.items():
        better = other.rms_residual < (1.0 - STRUCTURE_MARGIN) * fit.rms_residual
        if name in (structure, Structure.AFFINE) or not better or not other.success:
            continue
        if other.alpha > 0.0 and abs(fit.alpha / other.alpha - 1.0) > ALPHA_AGREEMENT:
            return (f"the {name} fit explains the record better (RMS residual {other.rms_residual:.3g} vs "
                    f"{fit.rms_residual:.3g}) with α {other.alpha:.4g}; the {structure} fit's α {fit.alpha:.4g} "
                    f"({fit.alpha / other.alpha - 1.0:+.0%}) is what its drag law needs, not the plant's")
    return None


def choose_fit(experiments: Sequence[FitRecord], primary: int, structure: Structure, df: Parameters,
               fit: RefinedFit | None) -> FitChoice:
    """Rules 1–6 of this module on ``fit`` (the primary's, or the joint one) against ``df`` of ``structure``."""
    if fit is None:
        return FitChoice(Estimator.DF, None, "no refined fit", primary)
    record = experiments[primary]
    flaw = _flaw(fit, structure, record.refined)
    if flaw is not None:
        return FitChoice(Estimator.DF, None, f"{flaw}: not trusted, the describing-function estimates are "
                                             f"used{_df_alpha(df, fit)}", primary)
    source, note = primary, ""
    other = _other_experiment(experiments, primary, structure, fit)
    if other is not None:
        source, fit, note = other
        record = experiments[source]
    df_alpha = _df_alpha(df, fit)
    try:
        # both on the same footing: with δ(t) fitted when the refined fit needed one
        refined_error = output_error(record.segment(), fit, fit.delay_s, fit.lag_s, varying_bias=fit.varying_bias)
        df_error = output_error(record.segment(), df_parameters(df, structure),
                                record.delay_s - record.delay_sampling_s, varying_bias=fit.varying_bias)
    except IdentificationError as exc:
        return FitChoice(Estimator.REFINED, fit, f"{note}refined α {fit.alpha:.4g}{df_alpha}; the describing "
                                                 f"function could not be simulated ({exc})", source)
    errors = f"output error {refined_error:.3g} vs the describing function's {df_error:.3g} on the same record"
    if not refined_error < df_error:
        return FitChoice(Estimator.DF, None, f"{note}the refined fit reproduces the oscillation no better than "
                                             f"the describing function ({errors}): not trusted, the "
                                             f"describing-function estimates are used{df_alpha}", source)
    return FitChoice(Estimator.REFINED, fit, f"{note}refined α {fit.alpha:.4g}, relative residual "
                                             f"{fit.relative_residual:.3g}, {errors}{df_alpha}", source)


def _df_alpha(df: Parameters, fit: RefinedFit) -> str:
    """The paper's estimate beside the refined one (one input, reported; it decides nothing alone)."""
    if df.alpha > 0.0:
        return f" (describing function's α {df.alpha:.4g}, refined {fit.alpha / df.alpha - 1.0:+.0%} from it)"
    return f" (describing function's α {df.alpha:.4g})"


def _other_experiment(experiments: Sequence[FitRecord], primary: int, structure: Structure,
                      fit: RefinedFit) -> tuple[int, RefinedFit, str] | None:
    """Rule 6: the other experiment's fit when the two disagree on α at the same input and it fits better."""
    if len(experiments) != 2 or fit.samples != experiments[primary].refined.get(structure, fit).samples:
        return None  # one experiment, or a joint fit (it already holds both)
    j = 1 - primary
    a, b = experiments[primary].relay_amplitude, experiments[j].relay_amplitude
    other = experiments[j].refined.get(structure)
    if other is None or abs(a - b) > SAME_INPUT * max(abs(a), abs(b)):
        return None
    if _flaw(other, structure, experiments[j].refined) is not None or other.lag_s > fit.lag_s:
        return None  # a lag trades against α along one limit cycle: a fit that needs one more is no better evidence
    if abs(fit.alpha / other.alpha - 1.0) <= ALPHA_AGREEMENT or other.relative_residual >= fit.relative_residual:
        return None
    note = (f"the experiments disagree at the same relay amplitude {a:.3g} (refined α {fit.alpha:.4g}, relative "
            f"residual {fit.relative_residual:.3g} vs α {other.alpha:.4g}, {other.relative_residual:.3g}): the "
            f"better-fitting experiment {j}'s fit is used; ")
    return j, other, note
