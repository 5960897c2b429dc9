"""The tuning pipeline on the FakeLink: identify, design, backup, write-verify, roll back, report."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from selfosc_mav.config import load_profile
from selfosc_mav.errors import (
    ConfigError,
    ExperimentAbort,
    ParameterError,
    ParameterTimeoutError,
    UnstableDesignError,
)
from selfosc_mav.link.base import MODE_ALT_HOLD, MODE_MANUAL, MODE_STABILIZE
from selfosc_mav.paramfile import read_params
from selfosc_mav.tune import TuneOptions, tune
from selfosc_mav.verify import VerificationAbort
from selfosc_mav.writeback import RestoreIncompleteError, restore_backup
from tests.support.fake_link import DEFAULT_PARAMS, FakeLink, FakePlant
from tests.support.flaky_link import FlakyLink

IPD_YAW = ["IPD_YAW_KI", "IPD_YAW_KP", "IPD_YAW_KD", "IPD_YAW_KNL", "IPD_YAW_RLIM", "IPD_YAW_FF"]
IPD_Z = ["IPD_Z_KI", "IPD_Z_KP", "IPD_Z_KD", "IPD_Z_KNL", "IPD_Z_RLIM", "IPD_Z_FF"]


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
    assert report.design.stability.stable is True
    assert report.written and report.verified
    for name, value in report.params_written.items():
        assert np.float32(link.read_param(name)) == np.float32(value)
    assert report.params_written["IPD_YAW_KI"] == pytest.approx(report.design.KI, rel=1e-6)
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
    assert report.model_choice.paper is not None and report.model_choice.paper.structure == "linear"
    assert report.model == "affine"
    assert report.identified_physical.alpha == pytest.approx(130.0, rel=0.01)
    assert report.identified_physical.k_lin == pytest.approx(200.0, rel=0.03)
    assert report.identified_physical.k_quad == pytest.approx(20.0, rel=0.3)
    assert not report.written and link.param_writes == []
    assert report.params_planned["IPD_Z_FF"] == pytest.approx(report.identified.delta)


def test_failed_write_rolls_back(tmp_path: Path) -> None:
    link = falcon_link()
    before = {n: link.read_param(n) for n in IPD_YAW}
    link.inject_param_no_echo("IPD_YAW_KD")  # never echoed, not even the rollback's: its state is unknown
    options = TuneOptions(axis="yaw", out_dir=tmp_path, restore_deadline_s=0.5)
    with pytest.raises(RestoreIncompleteError, match=r"IPD_YAW_KD.*restored IPD_YAW_KI, IPD_YAW_KP from the "
                                                     r"backup.*IPD_YAW_KD \(should be 0\).*UNKNOWN.*"
                                                     r"selfosc-mav restore .*backup-falcon-yaw-") as caught:
        tune(link, load_profile("falcon"), options)
    assert list(caught.value.unknown) == ["IPD_YAW_KD"] and caught.value.restored == ["IPD_YAW_KI", "IPD_YAW_KP"]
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


@pytest.mark.parametrize("chained", [True, False])
def test_unconfirmed_release_stops_the_tune_before_anything_is_written(tmp_path: Path, chained: bool) -> None:
    # the vehicle may still apply the last relay command: nothing more is done to it (unchained: no second
    # experiment; chained: the one release came after both), no write, the records kept
    link = falcon_link()
    link.inject_release_unconfirmed()
    profile = load_profile("falcon")
    profile = profile.model_copy(update={"yaw": profile.yaw.model_copy(update={"chain_experiments": chained})})
    with pytest.raises(ExperimentAbort) as caught:
        tune(link, profile, TuneOptions(axis="yaw", out_dir=tmp_path))
    assert caught.value.reason == "release_unconfirmed" and caught.value.release_confirmed is False
    assert "override release NOT confirmed" in str(caught.value)
    assert link.param_writes == []
    records = sorted(tmp_path.glob("*-exp*.record.json"))
    assert len(records) == (2 if chained else 1)
    assert all(json.loads(r.read_text())["release_confirmed"] is False for r in records)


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
    assert report.design.rate_limit is not None and math.isfinite(report.design.rate_limit)


def test_grossly_wrong_refined_fit_falls_back_to_the_describing_function(tmp_path: Path) -> None:
    from selfosc_mav.analysis import analyze_record
    from selfosc_mav.experiment.record import RunRecord
    from selfosc_mav.tune import identify_and_design

    link = falcon_link()
    profile = load_profile("falcon")
    outcome = tune(link, profile, TuneOptions(axis="yaw", out_dir=tmp_path, dry_run=True))
    analyzed = [analyze_record(RunRecord.load(p), profile.yaw, p) for p in outcome.records]
    options = TuneOptions(axis="yaw", out_dir=tmp_path, structure="linear")
    report, _, _ = identify_and_design("yaw", profile, analyzed, options, dialect="ipd")
    assert report.estimator == "refined"  # a sound fit is used
    fit = analyzed[0].refined["linear"]
    analyzed[0].refined["linear"] = fit.model_copy(update={"alpha": fit.alpha * 1.45})  # 45 % off: grossly wrong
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
    from selfosc_mav.results import Verification

    link = falcon_link()
    before = {n: link.read_param(n) for n in IPD_YAW}
    seen: list[dict[str, float]] = []
    script = list(results)

    def step(*_args: object, **_kwargs: object) -> Verification:
        seen.append({n: link.read_param(n) for n in IPD_YAW})
        result = script.pop(0)
        if isinstance(result, BaseException):
            raise result
        return Verification(step=0.5, nise=result, passed=result <= 0.05, threshold=0.05, duration_s=8.0)

    monkeypatch.setattr("selfosc_mav.transaction.verify_step_response", step)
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


# -- issue 10: guarded verification, "no answer" is never "no such parameter", nothing half-written ------------


def _mode_entries(link: FakeLink, mode: int) -> int:
    return sum(1 for _, event in link.events if event == f"mode {mode}")


def _after_the_experiments(link: FakeLink, action: Callable[[float], None]) -> Callable[[int, object], None]:
    """An on_experiment hook that, after the last experiment, schedules ``action(t)`` at vehicle time t = now +
    3 s: the verification settles 2 s in ALT_HOLD, so t falls 1 s into the step (the FakeLink's clock runs
    only with samples)."""

    def hook(number: int, _exp: object) -> None:
        if number == 2:
            action(link.time_s + 3.0)

    return hook


@pytest.mark.parametrize("pilot", ["mode", "disarm", "stick"])
def test_pilot_takeover_during_the_verification_step(tmp_path: Path, pilot: str) -> None:
    link = FlakyLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                     armed=True)
    before = {n: link.read_param(n) for n in IPD_YAW}
    actions: dict[str, Callable[[float], None]] = {
        "mode": lambda t: link.inject_mode_change(at_time_s=t, mode=MODE_STABILIZE),
        "disarm": lambda t: link.inject_disarm(at_time_s=t),
        "stick": lambda t: setattr(link, "stick", (t, 4, 1700)),  # RC 4 = yaw, the stepped channel
    }
    options = TuneOptions(axis="yaw", out_dir=tmp_path, verify=True)
    with pytest.raises(VerificationAbort) as caught:
        tune(link, load_profile("falcon"), options, on_experiment=_after_the_experiments(link, actions[pilot]))
    abort = caught.value
    assert abort.reason == {"mode": "mode_changed", "disarm": "disarmed", "stick": "pilot"}[pilot]
    assert abort.moved and "previous gains were restored" in str(abort) and "restored" in abort.parameters
    assert {n: link.read_param(n) for n in IPD_YAW} == before  # the new gains were not verified: backup back
    assert _mode_entries(link, MODE_ALT_HOLD) == 1  # no second (baseline) step
    if pilot == "mode":
        assert link.mode == MODE_STABILIZE  # the pilot's mode is kept: no mode change after theirs
        assert link.events[-1][1] == f"pilot set mode {MODE_STABILIZE}"
    saved = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert saved["written"] is False and any("verification step aborted" in n for n in saved["notes"])


def test_link_lost_during_the_verification_step_leaves_the_verified_writes(tmp_path: Path) -> None:
    link = falcon_link()
    options = TuneOptions(axis="yaw", out_dir=tmp_path, verify=True, restore_deadline_s=0.5)
    hook = _after_the_experiments(link, lambda t: link.inject_link_drop(at_time_s=t))
    with pytest.raises(VerificationAbort) as caught:
        tune(link, load_profile("falcon"), options, on_experiment=hook)
    assert caught.value.reason == "link_lost"
    saved = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    # Writes cannot succeed over a lost link: none is tried; the new set (read back equal) stays, and the
    # message says how to put the previous one back.
    assert len(link.param_writes) == len(IPD_YAW)
    assert f"selfosc-mav restore {saved['backup']}" in caught.value.parameters
    assert saved["written"] is True and saved["verified"] is True


def test_telemetry_lost_and_back_during_the_verification_step_restores(tmp_path: Path) -> None:
    link = FlakyLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                     armed=True)
    before = {n: link.read_param(n) for n in IPD_YAW}
    options = TuneOptions(axis="yaw", out_dir=tmp_path, verify=True)
    hook = _after_the_experiments(link, lambda t: setattr(link, "telemetry_gap_at", t))
    with pytest.raises(VerificationAbort, match=r"telemetry lost.*previous gains were restored") as caught:
        tune(link, load_profile("falcon"), options, on_experiment=hook)
    assert caught.value.reason == "link_lost"
    # the heartbeat is fresh again, so writes can succeed: the unverified gains are put back
    assert {n: link.read_param(n) for n in IPD_YAW} == before


def test_verify_step_that_cannot_fit_is_refused_before_anything_moves(tmp_path: Path) -> None:
    link = falcon_link()
    # FALCON heave envelope [1, 30] m (params/vehicles/falcon.toml): a 40 m step cannot fit from anywhere.
    options = TuneOptions(axis="heave", out_dir=tmp_path, verify=True, verify_step=40.0)
    with pytest.raises(ConfigError, match=r"--verify-step of 40 m down cannot fit .*\[1, 30\] m"):
        tune(link, load_profile("falcon"), options)
    assert link.samples_emitted == 0 and link.events == [] and link.param_writes == [] and link.overrides == []
    assert list(tmp_path.iterdir()) == []


def test_depth_step_refused_at_the_vehicles_depth(tmp_path: Path) -> None:
    link = falcon_link()  # heave plant at 5 m, the profile's setpoint depth
    before = {n: link.read_param(n) for n in IPD_Z}
    # 24 m fits the envelope from 1 m (25 <= 29.5) but not from the ~5-6 m the experiments and the approach to the
    # setpoint before the step leave the vehicle at (the fake has no depth hold: the approach ends on its time bound).
    options = TuneOptions(axis="heave", out_dir=tmp_path, verify=True, verify_step=24.0)
    refused = r"step of 24 m down from (5\.\d\d m would reach 29|6\.\d\d m would reach 30)\.\d\d m"
    with pytest.raises(VerificationAbort, match=refused) as caught:
        tune(link, load_profile("falcon"), options)
    assert caught.value.reason == "step_refused" and not caught.value.moved
    # the step's target was never sent (the experiments' depth approach sent the 5 m setpoint, nothing deeper)
    assert not any(kind == "depth_m" and value > 5.0 + 1e-9 for _, kind, value in link.targets)
    assert {n: link.read_param(n) for n in IPD_Z} == before


def test_heading_target_is_resent_every_second_of_vehicle_time() -> None:
    from selfosc_mav.design.model_function import model_function
    from selfosc_mav.verify import StepGuard, verify_step_response

    link = FakeLink(armed=True, sample_rate_hz=50.0)
    verify_step_response(link, "yaw", model_function("bessel", 1.5), math.radians(30.0), 5.0, 0.05,
                         guard=StepGuard(channel=4))
    sent = [t for t, kind, _ in link.targets if kind == "heading_rad"]
    assert sent[:3] == [sent[0]] * 3  # three copies at the start: there is no ACK
    times = sent[2:]
    gaps = np.diff(times)
    # ArduSub drops an attitude target 5 s after the last one (reference §5.4); we re-send every 1 s, on the
    # first 50 Hz sample at or past each second.
    assert len(times) in (5, 6)
    assert np.all(gaps >= 1.0 - 1e-9) and np.all(gaps <= 1.0 + 1.0 / 50.0 + 1e-9)
    assert link.mode == MODE_MANUAL  # the mode found is put back after a completed step


@pytest.mark.parametrize("axis", ["yaw", "heave"])
def test_excursion_during_the_verification_step(axis: str) -> None:
    from selfosc_mav.design.model_function import model_function
    from selfosc_mav.verify import StepGuard, verify_step_response

    # A vehicle drifting at 0.5 rad/s (yaw) or sinking at 1 m/s (heave) with nothing to stop it.
    link = FakeLink(yaw=FakePlant(k_lin=0.0, v0=0.5), heave=FakePlant(k_lin=0.0, x0=-2.0, v0=-1.0), armed=True)
    guard = StepGuard(channel=4 if axis == "yaw" else 3, max_excursion_rad=math.radians(10.0), min_depth_m=1.0,
                      max_depth_m=3.0)
    pattern = r"heading left its start by 10\.\d°, more than the allowed 10\.0°" if axis == "yaw" else \
        r"depth 3\.0\d m is outside the allowed \[1, 3\] m"
    with pytest.raises(VerificationAbort, match=pattern) as caught:
        verify_step_response(link, axis, model_function("bessel", 1.0), 0.1, 5.0, 0.05, guard=guard)  # type: ignore[arg-type]
    assert caught.value.reason == "excursion"
    if axis == "yaw":  # 10° at 0.5 rad/s: after 0.35 s
        assert 0.34 <= link.time_s <= 0.40
    else:  # from 2 m to 3 m at 1 m/s
        assert 0.98 <= link.time_s <= 1.06


def test_lost_read_back_answer_restores_and_says_no_answer(tmp_path: Path) -> None:
    link = FlakyLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                     armed=True)
    before = {n: link.read_param(n) for n in IPD_YAW}
    link.silent_after_write.add("IPD_YAW_KD")
    options = TuneOptions(axis="yaw", out_dir=tmp_path, read_deadline_s=0.5)
    with pytest.raises(ParameterError, match=r"read-back got no answer.*previous gains were restored") as caught:
        tune(link, load_profile("falcon"), options)
    assert "has no parameter" not in str(caught.value)
    assert {n: link.read_param(n) for n in IPD_YAW if n != "IPD_YAW_KD"} == {
        n: v for n, v in before.items() if n != "IPD_YAW_KD"}
    assert link.params["IPD_YAW_KD"] == before["IPD_YAW_KD"]
    saved = json.loads(next(tmp_path.glob("yaw-*.report.json")).read_text())
    assert saved["written"] is False and saved["verified"] is False


def test_one_lost_read_back_answer_changes_nothing(tmp_path: Path) -> None:
    link = FlakyLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                     armed=True)

    original_write = link.write_param

    def write_then_lose(name: str, value: float, retries: int = 3, timeout_s: float = 2.0) -> float:
        stored = original_write(name, value, retries, timeout_s)
        link.lost_reads[name] = 1  # the first read-back answer of every written name is lost
        return stored

    link.write_param = write_then_lose  # type: ignore[method-assign]
    report = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path)).report
    assert report.written and report.verified
    assert all(link.reads.count(n) >= 3 for n in IPD_YAW)  # backup, a lost read-back, the one answered


def test_backup_that_cannot_be_read_writes_nothing(tmp_path: Path) -> None:
    link = FlakyLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                     armed=True)
    link.lost_reads["IPD_YAW_KNL"] = 10**6
    options = TuneOptions(axis="yaw", out_dir=tmp_path, read_deadline_s=0.5)
    with pytest.raises(ParameterTimeoutError, match=r"nothing was written.*IPD_YAW_KNL: no answer"):
        tune(link, load_profile("falcon"), options)
    assert link.param_writes == [] and not list(tmp_path.glob("backup-*"))


ARDUSUB_46 = {n: v for n, v in DEFAULT_PARAMS.items() if not n.startswith("IPD_")}


@pytest.mark.parametrize("lost", [0, 1, 2])
def test_dialect_detection_survives_lost_answers(lost: int) -> None:
    from selfosc_mav.transaction import resolve_dialect

    link = FlakyLink(params=ARDUSUB_46)
    for name in ("IPD_YAW_KI", "PSC_D_POS_P", "PSC_POSZ_P"):
        link.lost_reads[name] = lost
    assert resolve_dialect(link, "auto", probe_timeout_s=5.0) == "ardusub-4.6"
    ipd = FlakyLink()
    ipd.lost_reads["IPD_YAW_KI"] = lost
    assert resolve_dialect(ipd, "auto", probe_timeout_s=5.0) == "ipd"


def test_undecidable_dialect_is_no_answer_not_bad_input(tmp_path: Path) -> None:
    link = FlakyLink(params=ARDUSUB_46, armed=True)
    link.list_fails = True  # and no probe is ever answered: nothing can decide
    for name in ("IPD_YAW_KI", "PSC_D_POS_P", "PSC_POSZ_P"):
        link.lost_reads[name] = 10**6
    options = TuneOptions(axis="yaw", out_dir=tmp_path, dialect_timeout_s=0.5)
    with pytest.raises(ParameterTimeoutError, match="cannot tell the parameter dialect: no answer") as caught:
        tune(link, load_profile("falcon"), options)
    assert not isinstance(caught.value, ConfigError)  # exit 1, not 2
    assert link.samples_emitted == 0 and link.param_writes == []


def test_tuned_parameter_file_only_for_an_accepted_design(tmp_path: Path) -> None:
    rejected, dry = tmp_path / "rejected", tmp_path / "dry"
    with pytest.raises(UnstableDesignError):
        tune(falcon_link(), load_profile("falcon"), TuneOptions(axis="yaw", out_dir=rejected, omega0_rad_s=0.2))
    assert not list(rejected.glob("*.tuned.parm"))
    assert json.loads(next(rejected.glob("yaw-*.report.json")).read_text())["tuned_params_file"] is None
    report = tune(falcon_link(), load_profile("falcon"), TuneOptions(axis="yaw", out_dir=dry, dry_run=True)).report
    [tuned] = list(dry.glob("*.tuned.parm"))
    assert report.tuned_params_file == str(tuned)
    assert read_params(tuned) == pytest.approx(report.params_planned, rel=1e-6)
    assert not list(dry.glob(".*.tmp"))  # written atomically: no temporary left behind
