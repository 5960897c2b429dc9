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
# The default run analyses two records of each axis, ``-m slow`` the others (each run's analysis is 3–9 s alone on
# this 2-core machine, 53 s for all nine; all five yaw runs were the suite's longest item, 65 s with three workers):
# yaw_default_sr is the one whose primary record is disturbed, yaw_w2_sr a clean one (the cheapest);
# depth_default_mpx4 has the 4 Hz stretch mid-run, depth_w12_sr is clean (traces README, "companion" runs).
YAW_RUNS = ("yaw_default_sr", "yaw_w2_sr")
YAW_RUNS_SLOW = ("yaw_default_sr2", "yaw_w3_sr", "yaw_w4_sr")
HEAVE_RUNS = ("depth_default_mpx4", "depth_w12_sr")
HEAVE_RUNS_SLOW = ("depth_default_sr", "depth_w05_sr")
# Truth of ArduPilot SITL's vectored submarine (traces README "Yaw plant in MANUAL", "Heave plant in MANUAL"):
# ψ̈ = 192·u|u| − 26.4·ψ̇|ψ̇|, z̈ = 9.81·u|u| + 0.06 − 6.57·ż|ż|, symmetric thrusters. In the force units of a
# u|u| map (f(1) = 1): yaw α = 1/192, k_xx = 26.4/192; heave α = 1/9.81, k_xx = 6.57/9.81, δ = −0.06/9.81 (x up,
# α ẍ + k_xx|ẋ|ẋ + δ = f: buoyancy lifts, δ < 0).
YAW_FORCE_TRUTH = {"alpha": 1.0 / 192.0, "k_quad": 26.4 / 192.0}
HEAVE_FORCE_TRUTH = {"alpha": 1.0 / 9.81, "k_quad": 6.57 / 9.81, "delta": -0.06 / 9.81}
# The yaw runs have one relay amplitude (C = 0.3), so the map is the profile's T200 curve (reverse 0.8): its
# force unit is the symmetric one times K_T200(C)/K_SITL(C) = 0.9C/C (ident/actuator.py equivalent_gain).
YAW_TRUTH = {name: 0.9 * value for name, value in YAW_FORCE_TRUTH.items()}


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


def _check_yaw(runs: dict[str, Identification]) -> None:
    choices = {run: (ident.structure, ident.estimator) for run, ident in runs.items()}
    assert set(choices.values()) == {(Structure.NONLINEAR, Estimator.REFINED)}, choices
    for run, ident in runs.items():
        got = ident.identified
        assert got.alpha == pytest.approx(YAW_TRUTH["alpha"], rel=0.15), (run, _sanity(ident))
        assert got.k_quad == pytest.approx(YAW_TRUTH["k_quad"], rel=0.15), (run, _sanity(ident))
        assert got.k_lin == 0.0  # the DF's k_lin ≈ 0.3 does not exist in this plant
        assert "output error" in _sanity(ident)
        # one relay amplitude: the profile's T200 curve, the same in every run
        assert ident.actuator is not None and ident.actuator.source == "profile", run
        assert (ident.actuator.exponent, ident.actuator.reverse_ratio) == (2.0, 0.8), run


# Long firmware records; the joint affine refinement of yaw_default_sr alone takes 30–80 s on a loaded 2-core
# machine, beyond the default 120 s budget with the other run.
@pytest.mark.timeout(600)
def test_the_recorded_yaw_runs_choose_the_refined_nonlinear_fit_near_the_truth() -> None:
    runs = {run: identify(_analysed(run)) for run in YAW_RUNS}
    _check_yaw(runs)
    # yaw_default_sr's primary record is disturbed (relative residual 0.33, α −60 %): the other experiment's
    # fit, at the same relay amplitude, is used, and the decision says so
    assert "experiment 1's fit is used" in _sanity(runs["yaw_default_sr"])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_other_recorded_yaw_runs_choose_the_refined_nonlinear_fit_near_the_truth() -> None:
    _check_yaw({run: identify(_analysed(run)) for run in YAW_RUNS_SLOW})


def _check_heave(runs: tuple[str, ...]) -> None:
    # Two relay amplitudes (0.4, 0.25) measure thrust ∝ |u|^1.9–2.2 (the profile's p 2) and, from the biases,
    # a symmetric thruster (r 0.95–0.99: SITL's, not the T200's 0.8). In the map's force units the two
    # experiments are one plant: the paper's rule, the residuals and the fit choice agree on quadratic drag in
    # every run (before the map: a linear model with the DF, the linear fit's α −55 % off).
    outcomes = {}
    for run in runs:
        ident = identify(_analysed(run))
        outcomes[run] = ident.structure
        assert ident.actuator is not None, run
        assert (ident.actuator.exponent, ident.actuator.reverse_ratio) == (2.0, 1.0), (run, ident.actuator)
        got = ident.identified
        # the recorded limit cycles give α 12–20 % below the open-loop model's (α 0.081–0.089, k_xx 0.55–0.64,
        # δ −0.0049 to −0.0064): what remains is the firmware plant's, not the map's (its t63 differs up and down)
        assert got.alpha == pytest.approx(HEAVE_FORCE_TRUTH["alpha"], rel=0.25), (run, _sanity(ident))
        assert got.k_quad == pytest.approx(HEAVE_FORCE_TRUTH["k_quad"], rel=0.2), (run, _sanity(ident))
        assert got.delta == pytest.approx(HEAVE_FORCE_TRUTH["delta"], rel=0.25), (run, _sanity(ident))
    assert set(outcomes.values()) == {Structure.NONLINEAR}, outcomes


def test_the_recorded_heave_runs_identify_the_u_abs_u_map_and_the_quadratic_drag_in_force_units() -> None:
    _check_heave(HEAVE_RUNS)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_other_recorded_heave_runs_identify_the_u_abs_u_map_and_the_quadratic_drag_in_force_units() -> None:
    _check_heave(HEAVE_RUNS_SLOW)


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


def test_a_fit_that_kept_a_varying_bias_is_said_in_the_report(falcon_yaw: list[AnalyzedExperiment]) -> None:
    from selfosc_mav.policy import VARYING_BIAS_NOTE

    primary = identify(falcon_yaw, structure="linear").primary_experiment
    assert VARYING_BIAS_NOTE not in " ".join(identify(falcon_yaw, structure="linear").notes)
    ident = identify(_with_fit(falcon_yaw, primary, "linear", varying_bias=True), structure="linear")
    # the δ(t) fit is compared with the describing function with δ(t) fitted for both, and still wins
    assert ident.estimator is Estimator.REFINED
    assert any(VARYING_BIAS_NOTE in n for n in ident.notes)
