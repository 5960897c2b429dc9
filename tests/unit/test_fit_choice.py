"""The refined fit or the describing function, by evidence (selfosc_mav.ident.fit_choice): recorded ArduSub runs and
synthetic failures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from selfosc_mav.analysis import AnalyzedExperiment, analyze_record
from selfosc_mav.config import load_profile
from selfosc_mav.enums import Estimator, Structure
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.policy import identify
from selfosc_mav.results import Identification, Rule
from selfosc_mav.tune import TuneOptions, tune
from tests.unit.test_tune_pipeline import falcon_link

COMPANION = Path(__file__).resolve().parents[2] / ".." / "shared" / "ardusub-sitl-traces" / "companion"
YAW_RUNS = ("yaw_default_sr", "yaw_default_sr2", "yaw_w2_sr", "yaw_w3_sr", "yaw_w4_sr")
HEAVE_RUNS = ("depth_default_mpx4", "depth_default_sr", "depth_w05_sr", "depth_w12_sr")
# Truth of ArduPilot SITL's vectored submarine at the relay amplitudes of these runs: traces README
# "Identification against the simulator's truth" (yaw at C = 0.3; heave at C = 0.25).
YAW_TRUTH = {"alpha": 0.0174, "k_quad": 0.458}
HEAVE_TRUTH = {"alpha": 0.408, "k_quad": 2.68}


def _analysed(run: str) -> list[AnalyzedExperiment]:
    folder = COMPANION / run
    if not folder.is_dir():
        pytest.skip(f"the recorded firmware runs are not beside the checkout ({folder} is absent)")
    [report] = folder.glob("*.report.json")
    profile = load_profile(json.loads(report.read_text(encoding="utf-8"))["vehicle"])
    out = []
    for path in sorted(folder.glob("*-exp*.record.json")):
        record = RunRecord.load(path)
        out.append(analyze_record(record, profile.for_axis(record.axis), path))
    return out


def _sanity(ident: Identification) -> str:
    return next(d.reason for d in ident.decisions if d.rule is Rule.REFINED_SANITY)


@pytest.fixture(scope="module")
def yaw_runs() -> dict[str, Identification]:
    return {run: identify(_analysed(run)) for run in YAW_RUNS}


# Five long firmware records; the joint affine refinement of yaw_default_sr alone takes 30–80 s on a loaded
# 2-core machine, beyond the default 120 s budget with the other runs.
@pytest.mark.timeout(600)
def test_the_recorded_yaw_runs_choose_the_refined_nonlinear_fit_near_the_truth(
        yaw_runs: dict[str, Identification]) -> None:
    choices = {run: (ident.structure, ident.estimator) for run, ident in yaw_runs.items()}
    assert set(choices.values()) == {(Structure.NONLINEAR, Estimator.REFINED)}, choices
    for run, ident in yaw_runs.items():
        got = ident.identified
        assert got.alpha == pytest.approx(YAW_TRUTH["alpha"], rel=0.15), (run, _sanity(ident))
        assert got.k_quad == pytest.approx(YAW_TRUTH["k_quad"], rel=0.15), (run, _sanity(ident))
        assert got.k_lin == 0.0  # the DF's k_lin ≈ 0.3 does not exist in this plant
        assert "output error" in _sanity(ident)
    # yaw_default_sr's primary record is disturbed (relative residual 0.33, α −60 %): the other experiment's
    # fit, at the same relay amplitude, is used, and the decision says so
    assert "experiment 1's fit is used" in _sanity(yaw_runs["yaw_default_sr"])


@pytest.mark.timeout(300)
def test_the_recorded_heave_runs_keep_the_describing_function_with_the_evidence_against_the_linear_fit() -> None:
    # The input-gain rule (thrust ∝ |u|^1.9–2.0) makes every heave design linear; the linear refined fit needs a
    # spurious 0.2–0.3 s lag (acausal delay) or is contradicted by the better-fitting nonlinear fit of the same
    # record (α 0.31–0.36 against the linear fit's 0.18–0.20; truth 0.408): the DF is used, in every run.
    outcomes = {}
    for run in HEAVE_RUNS:
        ident = identify(_analysed(run))
        reason = _sanity(ident)
        outcomes[run] = (ident.structure, ident.estimator)
        assert "acausal" in reason or "nonlinear fit explains the record better" in reason, (run, reason)
        assert ident.identified == ident.identified_df
        assert ident.identified.alpha == pytest.approx(HEAVE_TRUTH["alpha"], rel=0.2)
    assert set(outcomes.values()) == {(Structure.LINEAR, Estimator.DF)}, outcomes


# -- synthetic failures: the refined fit is clearly wrong, the describing function is used --------------------


@pytest.fixture(scope="module")
def falcon_yaw(tmp_path_factory: pytest.TempPathFactory) -> list[AnalyzedExperiment]:
    """The two FALCON yaw experiments on the FakeLink (paper Table 1 plant), analysed."""
    out = tmp_path_factory.mktemp("yaw")
    profile = load_profile("falcon")
    outcome = tune(falcon_link(), profile, TuneOptions(axis="yaw", out_dir=out, dry_run=True))
    return [analyze_record(RunRecord.load(p), profile.yaw, p) for p in outcome.records]


def _with_fit(experiments: list[AnalyzedExperiment], index: int, structure: str,
              **update: object) -> list[AnalyzedExperiment]:
    changed = []
    for i, e in enumerate(experiments):
        refined = dict(e.refined)
        if i == index:
            refined[structure] = refined[structure].model_copy(update=update)
        changed.append(AnalyzedExperiment(**{**e.__dict__, "refined": refined}))
    return changed


def test_a_sound_fit_is_used(falcon_yaw: list[AnalyzedExperiment]) -> None:
    ident = identify(falcon_yaw, structure="linear")
    assert ident.estimator is Estimator.REFINED
    assert "output error" in _sanity(ident)


@pytest.mark.parametrize(("update", "expected"), [
    ({"success": False, "message": "max evaluations"}, "did not converge (max evaluations)"),
    ({"delay_s": -0.06, "lag_s": 0.3, "fitted_lag": True}, "acausal"),  # a spurious lag
    ({"alpha_factor": 1.5}, "no better than the describing function"),  # a wrong α, residual left as it was
    ({"alpha_std_factor": 0.5}, "alpha"),  # α not determined (std half the value)
])
def test_a_wrong_refined_fit_falls_back_to_the_describing_function(
        falcon_yaw: list[AnalyzedExperiment], update: dict[str, object], expected: str) -> None:
    primary = identify(falcon_yaw, structure="linear").primary_experiment
    fit = falcon_yaw[primary].refined["linear"]
    changes: dict[str, object] = dict(update)
    if "alpha_factor" in changes:
        changes = {"alpha": fit.alpha * float(changes.pop("alpha_factor"))}  # type: ignore[arg-type]
    if "alpha_std_factor" in changes:
        factor = float(changes.pop("alpha_std_factor"))  # type: ignore[arg-type]
        changes = {"std": fit.std.model_copy(update={"alpha": fit.alpha * factor})}
    ident = identify(_with_fit(falcon_yaw, primary, "linear", **changes), structure="linear")
    reason = _sanity(ident)
    assert ident.estimator is Estimator.DF, reason
    assert expected in reason and "not trusted" in reason
    assert ident.identified == ident.identified_df
    assert reason in ident.notes
