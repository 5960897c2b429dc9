"""The refinement in the pipeline: measured loop delay, DF correction, estimator choice, stop by evidence.

References: synthetic records from the sampled relay loop of test_refine (true linear plant with FALCON's
Table 1 I_r = 80, k_r = 300 behind a 600 N·m full scale, 20 Hz, 50 ms latency), and the FakeLink FALCON yaw
plant of Table 1 for the live experiment.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from selfosc_mav.analysis import analyze_record
from selfosc_mav.config import load_profile
from selfosc_mav.experiment.plan import ExperimentPlan
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.link.base import Axis
from selfosc_mav.tune import TuneOptions, identify_and_design
from tests.support.fake_link import FakeLink, FakePlant
from tests.support.relay_loop import sampled_relay_loop
from tests.unit.test_refine import FALCON_RELAY, FALCON_YAW

ALPHA, K_LIN = FALCON_YAW[0], FALCON_YAW[1]


def _loop_record(axis: Axis, plant: tuple[float, float, float], relay: RelaySettings, *, noise: float, seed: int,
                 t_end_s: float) -> RunRecord:
    """A run record of sampled_relay_loop on ``plant`` (α, k_x, k_xx; no bias) at 20 Hz with 50 ms latency."""
    t, y, u, i0, _ = sampled_relay_loop(*plant, 0.0, relay, rate_hz=20.0, latency_s=0.05, noise=noise, seed=seed,
                                        t_end_s=t_end_s)
    record = RunRecord(axis=axis, vehicle_system_id=1, hysteresis=relay.hysteresis,
                       relay_amplitude=relay.amplitude, setpoint=0.0, started_utc="2026-01-01T00:00:00+00:00",
                       outcome="complete", relay_start_index=i0, telemetry_rate_hz=20.0)
    for ti, yi, ui in zip(t, y, u, strict=True):
        record.append(float(ti), float(yi), 0.0, float(-yi), float(ui))
    return record


def _record(seed: int, relay: RelaySettings = FALCON_RELAY) -> RunRecord:
    return _loop_record("yaw", (ALPHA, K_LIN, 0.0), relay, noise=math.radians(0.2), seed=seed, t_end_s=20.0)


def test_delay_is_measured_and_corrects_the_describing_function() -> None:
    ax = load_profile("falcon").yaw
    exp = analyze_record(_record(seed=5), ax)
    # transport: the 50 ms latency of the loop, fitted; sampling: half of the 50 ms sample interval on average
    assert exp.delay_source == "fitted"
    assert exp.delay_transport_s == pytest.approx(0.05, abs=0.005)
    assert exp.delay_transport_std_s is not None and 0.0 < exp.delay_transport_std_s < 0.01
    assert exp.delay_sampling_s == pytest.approx(0.025, abs=0.01)
    assert exp.delay_s == pytest.approx(exp.delay_sampling_s + exp.delay_transport_s)
    # issue 4: the uncorrected describing function at 20 Hz + 50 ms is off by tens of %; the delay-corrected
    # one comes much closer, and the refined fit closest
    assert exp.estimates_paper is not None
    err_paper = abs(exp.estimates_paper.alpha / ALPHA - 1.0)
    err_corrected = abs(exp.estimates.alpha / ALPHA - 1.0)
    assert err_paper > 0.15
    assert err_corrected < 0.5 * err_paper
    assert exp.refined["linear"].alpha == pytest.approx(ALPHA, rel=0.02)
    assert exp.refined["linear"].k_lin == pytest.approx(K_LIN, rel=0.02)


def test_given_latency_is_kept_and_reported() -> None:
    exp = analyze_record(_record(seed=6), load_profile("falcon").yaw, extra_delay_s=0.04)
    assert exp.delay_source == "given" and exp.delay_transport_s == 0.04


def test_estimator_choice_and_refined_evidence() -> None:
    profile = load_profile("falcon")
    exps = [analyze_record(_record(seed=7), profile.yaw),
            analyze_record(_record(8, RelaySettings(math.radians(20.0), 0.5)), profile.yaw)]
    refined, _, _ = identify_and_design("yaw", profile, exps, TuneOptions(axis="yaw", out_dir=Path(".")), "ipd")
    df, _, _ = identify_and_design("yaw", profile, exps, TuneOptions(axis="yaw", out_dir=Path("."),
                                                                     estimator="df"), "ipd")
    assert refined.estimator == "refined" and df.estimator == "df"
    assert refined.identified == refined.identified_refined
    assert df.identified == df.identified_df
    assert refined.identified.alpha == pytest.approx(ALPHA, rel=0.02)
    assert refined.model == "linear"  # the paper's rule on a linear plant
    evidence = refined.model_choice.refined_evidence
    assert evidence is not None
    assert evidence.suggested == "linear"  # quadratic drag does not explain a linear plant
    assert set(evidence.rms_total) == {"linear", "nonlinear", "affine"}
    summary = refined.experiments[0]
    assert summary.refined is not None and summary.refined["linear"].ci95("alpha")[0] < ALPHA
    assert summary.delay_source == "fitted" and summary.periods_elapsed is not None


def _falcon_plan(**overrides: object) -> ExperimentPlan:
    base: dict[str, object] = {"axis": "yaw", "channel": 4, "relay": FALCON_RELAY, "settle_s": 0.5,
                               "max_duration_s": 30.0, "telemetry_rate_hz": 50.0}
    base.update(overrides)
    return ExperimentPlan(**base)  # type: ignore[arg-type]


def _falcon_link() -> FakeLink:
    return FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=50.0,
                    armed=True)


def test_experiment_stops_by_evidence_within_eight_periods() -> None:
    result = RelayExperiment(_falcon_link(), _falcon_plan()).run()
    assert result.stop_reason == "evidence"
    cycle = result.limit_cycle
    assert cycle.cycles_used == 3  # evidence_min_cycles, after 1 discarded cycle
    periods = (result.record.time_s[-1] - cycle.switch_times_s[0]) / cycle.period_s
    assert periods <= 8.0
    assert "stopped by evidence" in result.record.message


def test_without_evidence_the_steady_test_decides() -> None:
    result = RelayExperiment(_falcon_link(), _falcon_plan(evidence_min_cycles=None)).run()
    assert result.stop_reason == "steady" and result.limit_cycle.cycles_used >= 4


def test_unreachable_evidence_threshold_falls_back_to_steady() -> None:
    result = RelayExperiment(_falcon_link(), _falcon_plan(evidence_rel_std=1e-12)).run()
    assert result.stop_reason == "steady"


def test_cycle_cap_stops_an_experiment_that_never_settles_by_the_tests() -> None:
    # neither evidence (disabled) nor the steady test (impossible tolerance) can stop it: the cap does
    plan = _falcon_plan(evidence_min_cycles=None, steady_tol=1e-12, max_cycles=3)
    result = RelayExperiment(_falcon_link(), plan).run()
    assert result.stop_reason == "max_cycles"
    assert result.limit_cycle.cycles_used == 3


def test_affine_drag_is_judged_on_the_joint_fit_of_both_experiments() -> None:
    """Linear plus quadratic drag at two relay amplitudes, under 1 cm noise at 20 Hz with 50 ms latency.

    Truth: BlueROV2 Heavy heave of params/sim/bluerov2_heavy.toml in command units (160 N full scale):
    α = (13.5 + 18.69)/160, k_x = 33/160, k_xx = 190/160; the linear term carries about 30% of the drag at
    the oscillation's speed. One limit cycle cannot separate the two terms under this noise; the two
    experiments together do, so the affine model (15) is chosen and both drag terms come out right.
    """
    alpha, k_lin, k_quad = (13.5 + 18.69) / 160.0, 33.0 / 160.0, 190.0 / 160.0
    profile = load_profile("bluerov2_heavy")
    exps = []
    for seed, relay in ((11, RelaySettings(0.1, 0.4)), (12, RelaySettings(0.1, 0.25))):
        record = _loop_record("heave", (alpha, k_lin, k_quad), relay, noise=0.01, seed=seed, t_end_s=40.0)
        exps.append(analyze_record(record, profile.heave))
    report, _, _ = identify_and_design("heave", profile, exps, TuneOptions(axis="heave", out_dir=Path(".")), "ipd")
    evidence = report.model_choice.refined_evidence
    assert evidence is not None and evidence.affine_judged_on == "joint"
    assert report.model == "affine"
    assert 0.15 < evidence.affine_drag_shares["k_lin"] < 0.45
    ident = report.identified
    assert ident.alpha == pytest.approx(alpha, rel=0.03)
    assert ident.k_lin == pytest.approx(k_lin, rel=0.15)
    assert ident.k_quad == pytest.approx(k_quad, rel=0.05)


def test_a_thrust_gain_growing_with_the_command_is_identified_as_the_thruster_map() -> None:
    """BlueROV2 heave inertia (params/sim/bluerov2_heavy.toml) with quadratic drag only, k_xx = 250/160, behind
    a symmetric quadratic thruster map f(u) = u|u|.

    For the relay's two-level signal ±C that map is exactly a gain K(C) = C (module docstring of
    selfosc_mav.ident.input_gain), so the experiment at C sees the plant (α, k_x, k_xx)/C. α̃ then scales as
    1/C between the experiments: thrust ∝ |u|^2, as the profile declares (T200); the biases (none) show a
    symmetric thruster, not the declared reverse ratio 0.8. In the map's force units both experiments are one
    plant, the quadratic drag the paper's rule and the residuals find (selfosc_mav.ident.map_fit, force_units).
    """
    alpha, k_lin, k_quad = (13.5 + 18.69) / 160.0, 0.0, 250.0 / 160.0
    profile = load_profile("bluerov2_heavy")
    exps = []
    for seed, relay in ((11, RelaySettings(0.1, 0.4)), (12, RelaySettings(0.1, 0.25))):
        gain = relay.amplitude
        record = _loop_record("heave", (alpha / gain, k_lin / gain, k_quad / gain), relay, noise=0.002, seed=seed,
                              t_end_s=40.0)
        exps.append(analyze_record(record, profile.heave))
    report, design, _ = identify_and_design("heave", profile, exps, TuneOptions(axis="heave", out_dir=Path(".")),
                                            "ipd")
    gain_info = report.model_choice.input_gain
    assert gain_info is not None
    assert gain_info.exponent == pytest.approx(2.0, abs=0.1)  # analytic: K(C) = C
    assert gain_info.command_dependent is True
    assert report.actuator is not None
    assert report.actuator.exponent == 2.0 and report.actuator.reverse_ratio == 1.0
    assert report.actuator.dead_band == pytest.approx(25.0 / 400.0)  # the profile's: the relay cannot see it
    assert report.model == "nonlinear" and design.k_nl > 0.0
    ident = report.identified  # force units: the plant itself
    assert ident.alpha == pytest.approx(alpha, rel=0.03)
    assert ident.k_quad == pytest.approx(k_quad, rel=0.05)
    assert any("thruster map" in note for note in report.notes)
    assert report.identified_physical is None  # the profile gives no full scale


def test_a_forced_quadratic_structure_without_quadratic_drag_is_refused_by_name() -> None:
    # FALCON's linear yaw plant: the paper's affine solution (15) of the two experiments has k_xx < 0, which
    # the design clamps to 0; a quadratic design needs k_xx > 0 (eq. 12), so the user's option is named.
    from selfosc_mav.errors import ConfigError

    profile = load_profile("falcon")
    exps = [
        analyze_record(_record(seed=7), profile.yaw),
        analyze_record(_record(8, RelaySettings(math.radians(20.0), 0.5)), profile.yaw),
    ]
    options = TuneOptions(axis="yaw", out_dir=Path("."), structure="affine", estimator="df")
    with pytest.raises(ConfigError, match=r"--structure affine: the fit found no quadratic drag"):
        identify_and_design("yaw", profile, exps, options, "ipd")
    auto, _, _ = identify_and_design("yaw", profile, exps, TuneOptions(axis="yaw", out_dir=Path(".")), "ipd")
    assert auto.model == "linear"
