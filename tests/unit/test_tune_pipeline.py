"""The tuning pipeline on the FakeLink: identify, design, backup, write-verify, roll back, report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from selfosc_mav.config import load_profile
from selfosc_mav.errors import ExperimentAbort, ParameterError, UnstableDesignError
from selfosc_mav.link.fake import FakeLink, FakePlant
from selfosc_mav.paramfile import read_params
from selfosc_mav.tune import TuneOptions, tune
from selfosc_mav.writeback import restore_backup

IPD_YAW = ["IPD_YAW_KI", "IPD_YAW_KP", "IPD_YAW_KD", "IPD_YAW_KNL", "IPD_YAW_RLIM", "IPD_YAW_FF"]


def falcon_link() -> FakeLink:
    # True models of paper Tables 1 and 3 behind 600 N·m / 400 N full-scale commands.
    return FakeLink(
        yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0),
        heave=FakePlant(alpha=130.0, k_lin=200.0, k_quad=20.0, delta=10.0, full_scale=400.0, x0=-5.0),
        sample_rate_hz=200.0,
        armed=True,
    )


def test_tune_yaw_writes_verified_gains_with_backup(tmp_path: Path) -> None:
    link = falcon_link()
    before = {n: link.read_param(n) for n in IPD_YAW}
    outcome = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path))
    report = outcome.report
    # Paper §4.1: the two FALCON yaw experiments choose the linear model.
    assert report.model == "linear"
    assert report.primary_experiment == 0  # X_m/x_a = 1.4 is closer to 1.5 than 1.22 (paper §4.1)
    # Table 2 estimates in N·m units, within 3% (200 Hz sampled relay, delay-corrected describing function).
    assert report.identified_df_physical is not None
    assert report.identified_df_physical.alpha == pytest.approx(78.97, rel=0.03)
    assert report.identified_df_physical.k_lin == pytest.approx(298.48, rel=0.03)
    # The design uses the refined estimates: Table 1 truth I_r = 80, and for a linear model of the affine
    # plant the equivalent damping k_r + (8/3π)·k_rr·X_m·ω ≈ 300 + 0.85·10·0.92 ≈ 308 N·m·s.
    assert report.estimator == "refined"
    assert report.identified_physical is not None
    assert report.identified_physical.alpha == pytest.approx(80.0, rel=0.01)
    assert report.identified_physical.k_lin == pytest.approx(308.0, rel=0.01)
    assert report.design["stability"]["stable"] is True
    assert report.written and report.verified
    for name, value in report.params_written.items():
        assert np.float32(link.read_param(name)) == np.float32(value)
    assert report.params_written["IPD_YAW_KI"] == pytest.approx(report.design["KI"], rel=1e-6)
    assert report.backup is not None
    assert read_params(Path(report.backup)) == before
    saved = json.loads(outcome.report_path.read_text())
    assert saved["axis"] == "yaw" and saved["params_written"] == report.params_written
    for key in ("hysteresis", "relay_amplitude", "amplitude", "frequency_rad_s", "t_high_s", "t_low_s",
                "periods_used", "duration_s", "estimates"):
        assert key in saved["experiments"][0]
    assert len(outcome.records) == 2 and all(p.exists() for p in outcome.records)
    assert Path(report.tuned_params_file or "").exists()


def test_tune_depth_identifies_bias(tmp_path: Path) -> None:
    link = falcon_link()
    report = tune(link, load_profile("falcon"), TuneOptions(axis="heave", out_dir=tmp_path, dry_run=True)).report
    assert report.identified_physical is not None
    df = report.experiments[0].estimates  # experiment 1 = Table 4 row 1, describing function (linear model)
    # Table 3: δ = 10 N (weight − buoyancy); eq. (6) from the asymmetric half-periods, and the refined fit.
    assert df.delta * 400.0 == pytest.approx(10.0, abs=0.5)
    assert report.identified_physical.delta == pytest.approx(10.0, abs=0.5)
    # Table 4: m̃ 127.79, k̃_w 205.75 (continuous time); the sampled loop lands within 5%.
    assert df.alpha * 400.0 == pytest.approx(127.79, rel=0.05)
    assert df.k_lin * 400.0 == pytest.approx(205.75, rel=0.05)
    # The paper's rule picks the linear model (§4.1 heave); the refined fits' residuals show both drag terms
    # of the true affine plant (Table 3: m_w 130, k_w 200, k_ww 20), and the design uses them.
    assert report.model_choice["structure"] == "linear"
    assert report.model == "affine"
    assert report.identified_physical.alpha == pytest.approx(130.0, rel=0.01)
    assert report.identified_physical.k_lin == pytest.approx(200.0, rel=0.03)
    assert report.identified_physical.k_quad == pytest.approx(20.0, rel=0.3)
    assert not report.written and link.param_writes == []
    assert report.params_planned["IPD_Z_FF"] == pytest.approx(report.identified.delta)


def test_failed_write_rolls_back(tmp_path: Path) -> None:
    link = falcon_link()
    before = {n: link.read_param(n) for n in IPD_YAW}
    link.inject_param_no_echo("IPD_YAW_KD")
    with pytest.raises(ParameterError, match=r"IPD_YAW_KD.*restored IPD_YAW_KI, IPD_YAW_KP from the backup"):
        tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path))
    assert {n: link.read_param(n) for n in IPD_YAW} == before
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["written"] is False


def test_unstable_design_is_not_written(tmp_path: Path) -> None:
    link = falcon_link()
    # Condition (23): k̃/α̃ = 3.78 must stay below (2/3)(9a1a2 − 10a3)/(a1a3), which scales with ω0:
    # 17.84 at ω0 = 1.5 (paper §4.1), so about 2.4 at ω0 = 0.2 — rejected.
    options = TuneOptions(axis="yaw", out_dir=tmp_path, omega0_rad_s=0.2)
    with pytest.raises(UnstableDesignError, match=r"condition \(23\)"):
        tune(link, load_profile("falcon"), options)
    assert link.param_writes == []
    report = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert report["design"]["stability"]["stable"] is False


def test_aborted_experiment_writes_nothing(tmp_path: Path) -> None:
    link = falcon_link()
    link.inject_link_drop(after_samples=1500)
    with pytest.raises(ExperimentAbort):
        tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path))
    assert link.param_writes == []
    records = sorted(tmp_path.glob("*.record.json"))
    assert records, "the record of the aborted run must be saved"


def test_restore_puts_backup_back(tmp_path: Path) -> None:
    link = falcon_link()
    before = {n: link.read_param(n) for n in IPD_YAW}
    report = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path)).report
    assert report.backup is not None
    assert {n: link.read_param(n) for n in IPD_YAW} != before
    restore_backup(link, read_params(Path(report.backup)))
    assert {n: link.read_param(n) for n in IPD_YAW} == before


def test_nonlinear_choice_on_quadratic_plant(tmp_path: Path) -> None:
    # VideoRay, paper Table 5: I_r 1.018, k_r 0, k_rr 1.257 behind a 2 N·m full scale.
    link = FakeLink(yaw=FakePlant(alpha=1.018, k_lin=0.0, k_quad=1.257, full_scale=2.0), sample_rate_hz=200.0,
                    armed=True)
    report = tune(link, load_profile("videoray"), TuneOptions(axis="yaw", out_dir=tmp_path, dry_run=True)).report
    assert report.model == "nonlinear"  # paper §4.2
    assert report.identified_physical is not None and report.identified_df_physical is not None
    # Table 6: Ĩ_r 0.98, k̃_rr 1.305 (describing function).
    assert report.identified_df_physical.alpha == pytest.approx(0.98, rel=0.05)
    assert report.identified_df_physical.k_quad == pytest.approx(1.305, rel=0.05)
    # refined, used by the design: Table 5 truth I_r 1.018, k_rr 1.257.
    assert report.identified_physical.alpha == pytest.approx(1.018, rel=0.01)
    assert report.identified_physical.k_quad == pytest.approx(1.257, rel=0.01)
    assert report.design["rate_limit"] is not None and math.isfinite(report.design["rate_limit"])


def test_grossly_wrong_refined_fit_falls_back_to_the_describing_function(tmp_path: Path) -> None:
    import dataclasses

    from selfosc_mav.experiment.record import RunRecord
    from selfosc_mav.tune import REFINED_ALPHA_SANITY, analyze_record, identify_and_design

    link = falcon_link()
    profile = load_profile("falcon")
    outcome = tune(link, profile, TuneOptions(axis="yaw", out_dir=tmp_path, dry_run=True))
    analyzed = [analyze_record(RunRecord.load(p), profile.yaw, p) for p in outcome.records]
    options = TuneOptions(axis="yaw", out_dir=tmp_path, structure="linear")
    report, _, _ = identify_and_design("yaw", profile, analyzed, options, dialect="ipd")
    assert report.estimator == "refined"  # a sound fit is used
    fit = analyzed[0].refined["linear"]
    analyzed[0].refined["linear"] = dataclasses.replace(fit, alpha=fit.alpha * (1.0 + 1.5 * REFINED_ALPHA_SANITY))
    report, design, _ = identify_and_design("yaw", profile, analyzed, options, dialect="ipd")
    assert report.estimator == "df"
    assert any("not trusted" in note for note in report.notes)
    assert report.identified == report.identified_df
    # Eq. (10): K_I = α̃/a3 with the describing function's α̃.
    integral_gain = design.KI
    assert integral_gain == pytest.approx(report.identified.alpha / design.a3)


def _link_with_scripted_steps(
    monkeypatch: pytest.MonkeyPatch, *results: float | BaseException
) -> tuple[FakeLink, dict[str, float], list[dict[str, float]]]:
    """A FALCON FakeLink whose closed-loop steps (it has no hold controllers) give scripted NISE values.

    Returns the link, its IPD_YAW_* values before tuning, and (filled as steps run) the values it held at
    each step."""
    from selfosc_mav.report import VerificationSummary

    link = falcon_link()
    before = {n: link.read_param(n) for n in IPD_YAW}
    seen: list[dict[str, float]] = []
    script = list(results)

    def step(*_args: object, **_kwargs: object) -> VerificationSummary:
        seen.append({n: link.read_param(n) for n in IPD_YAW})
        result = script.pop(0)
        if isinstance(result, BaseException):
            raise result
        return VerificationSummary(step=0.5, nise=result, passed=result <= 0.05, threshold=0.05, duration_s=8.0)

    monkeypatch.setattr("selfosc_mav.tune.verify_step_response", step)
    return link, before, seen


def test_failed_verification_keeps_the_previous_gains_when_they_do_better(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    link, before, seen = _link_with_scripted_steps(monkeypatch, 0.5, 0.2)
    report = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path, verify=True)).report
    assert report.verification is not None and report.verification.reverted
    assert report.verification.nise == 0.5 and report.verification.baseline_nise == 0.2
    assert seen[0] != before and seen[1] == before  # new gains stepped first, then the previous ones
    assert {n: link.read_param(n) for n in IPD_YAW} == before
    assert any("previous gains did better" in n for n in report.notes)


def test_failed_verification_keeps_the_new_gains_when_the_previous_do_worse(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    link, before, seen = _link_with_scripted_steps(monkeypatch, 0.5, 0.9)
    report = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path, verify=True)).report
    assert report.verification is not None and not report.verification.reverted
    assert report.verification.baseline_nise == 0.9
    assert seen[1] == before
    assert {n: link.read_param(n) for n in IPD_YAW} == seen[0] != before  # written again, verified
    assert report.verified


def test_interrupt_during_the_baseline_step_leaves_the_previous_gains(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    link, before, _ = _link_with_scripted_steps(monkeypatch, 0.5, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path, verify=True))
    assert {n: link.read_param(n) for n in IPD_YAW} == before
    saved = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert saved["verification"]["reverted"] is True and saved["verification"]["baseline_nise"] is None


def test_revert_on_fail_restores_without_a_second_step(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    link, before, seen = _link_with_scripted_steps(monkeypatch, 0.5)
    options = TuneOptions(axis="yaw", out_dir=tmp_path, verify=True, revert_on_fail=True)
    report = tune(link, load_profile("falcon"), options).report
    assert len(seen) == 1 and report.verification is not None and report.verification.reverted
    assert {n: link.read_param(n) for n in IPD_YAW} == before
