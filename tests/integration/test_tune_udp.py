"""tune-yaw / tune-depth over real UDP against the bundled simulator reproduce the paper (issue 4).

The simulator runs the true models of the paper's Tables 1, 3 and 5 (params/sim/*.toml); the companion sees
only params/vehicles/*.toml. Tolerances: 3% on X_m, ω and the estimates (the sampled, delayed loop vs the
paper's continuous-time simulation), δ within 0.5 N (issue 4).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from selfosc_mav.paramfile import read_params
from sim.testing import SimProcess
from tests.integration.conftest import Observer, run_cli


def tune(sim: SimProcess, profile: str, command: str, out: Path, *extra: str) -> dict[str, Any]:
    report_path = out / f"{command}.json"
    run = run_cli("--connect", f"udpout:{sim.address}", "--profile", profile, command, "--arm", "--quiet",
                  "--out", str(out), "--json", str(report_path), *extra)
    # exit 4 for a dry run: nothing changed on the vehicle (README "Exit status")
    assert run.code == (4 if "--dry-run" in extra else 0), run.stderr + run.stdout
    report: dict[str, Any] = json.loads(report_path.read_text())
    return report


def df_physical(report: dict[str, Any], index: int) -> dict[str, float]:
    """Describing-function estimates of experiment ``index`` (eqs. 3–6) in physical units (× full scale)."""
    fs = report["full_scale"]
    return {k: v * fs for k, v in report["experiments"][index]["estimates"].items()}


def assert_gains_on_vehicle(obs: Observer, report: dict[str, Any]) -> None:
    assert report["written"] and report["verified"]
    for name, value in report["params_written"].items():
        assert np.float32(obs.read_param(name)) == np.float32(value), name


def test_tune_yaw_falcon_reproduces_table_2(start_sim: Callable[..., SimProcess],
                                            observer: Callable[[str], Observer], tmp_path: Path) -> None:
    sim = start_sim("falcon")
    report = tune(sim, "falcon", "tune-yaw", tmp_path, "--verify")
    exp1, exp2 = report["experiments"]
    # Paper Table 2, row 1 (x_a = 10°, C = 300 N·m): X_m 14° (printed rounded), ω 3.722 rad/s.
    assert math.degrees(exp1["amplitude"]) == pytest.approx(14.0, rel=0.03)
    assert exp1["frequency_rad_s"] == pytest.approx(3.722, rel=0.03)
    # Row 2 (x_a = 20°): X_m 24.4°, ω 2.547 rad/s.
    assert math.degrees(exp2["amplitude"]) == pytest.approx(24.4, rel=0.03)
    assert exp2["frequency_rad_s"] == pytest.approx(2.547, rel=0.03)
    # Row 1 describing-function estimates Ĩ_r 78.97, k̃_r 298.48 [N·m units]; the paper's choice: linear (§4.1).
    assert report["primary_experiment"] == 0  # X_m/x_a 1.4 is nearer 1.5 than 1.22 (§4.1)
    assert df_physical(report, 0)["alpha"] == pytest.approx(78.97, rel=0.03)
    assert df_physical(report, 0)["k_lin"] == pytest.approx(298.48, rel=0.03)
    assert report["model_choice"]["structure"] == "linear"
    # The refined (output-error) fit used by the design recovers the true inertia, Table 1: I_r = 80.
    assert report["estimator"] == "refined"
    assert report["identified_physical"]["alpha"] == pytest.approx(80.0, rel=0.01)
    assert report["design"]["stability"]["stable"] is True
    assert_gains_on_vehicle(observer(sim.address), report)
    # The heading step on the new gains follows the Bessel model function (ω0 = 1.5 rad/s).
    assert report["verification"]["passed"] and report["verification"]["nise"] < 0.05
    assert Path(report["backup"]).exists() and Path(report["tuned_params_file"]).exists()
    # The way back: restore puts the values found before the first write back, verified.
    obs = observer(sim.address)
    run = run_cli("--connect", f"udpout:{sim.address}", "restore", report["backup"])
    assert run.code == 0, run.stderr
    assert "restored 6 parameters" in run.stdout
    for name, value in read_params(Path(report["backup"])).items():
        assert np.float32(obs.read_param(name)) == np.float32(value), name


def test_tune_depth_falcon_reproduces_table_4(start_sim: Callable[..., SimProcess],
                                              observer: Callable[[str], Observer], tmp_path: Path) -> None:
    sim = start_sim("falcon")
    report = tune(sim, "falcon", "tune-depth", tmp_path, "--verify")
    exp1, exp2 = report["experiments"]
    # Paper Table 4: X_m 0.664 m, ω 1.405 (C = 200 N); 0.594 m, 0.935 (C = 100 N).
    assert exp1["amplitude"] == pytest.approx(0.664, rel=0.03)
    assert exp1["frequency_rad_s"] == pytest.approx(1.405, rel=0.03)
    assert exp2["amplitude"] == pytest.approx(0.594, rel=0.03)
    assert exp2["frequency_rad_s"] == pytest.approx(0.935, rel=0.03)
    phys = df_physical(report, 0)
    # Table 4 row 1: m̃ 127.79, k̃_w 205.75; Table 3: δ = 10 N (weight − buoyancy), eq. (6) within 0.5 N.
    assert phys["alpha"] == pytest.approx(127.79, rel=0.03)
    assert phys["k_lin"] == pytest.approx(205.75, rel=0.03)
    assert phys["delta"] == pytest.approx(10.0, abs=0.5)
    assert report["model_choice"]["structure"] == "linear"  # the paper's rule, §4.1
    assert_gains_on_vehicle(observer(sim.address), report)
    assert report["verification"]["passed"]


def test_tune_yaw_videoray_reproduces_table_6(start_sim: Callable[..., SimProcess], tmp_path: Path) -> None:
    sim = start_sim("videoray")
    report = tune(sim, "videoray", "tune-yaw", tmp_path, "--verify")
    exp1 = report["experiments"][0]
    # Paper Table 6 row 1 (x_a = 20°, C = 1 N·m): X_m 35.12°, ω 1.32; Ĩ_r 0.98, k̃_rr 1.305.
    assert math.degrees(exp1["amplitude"]) == pytest.approx(35.12, rel=0.03)
    assert exp1["frequency_rad_s"] == pytest.approx(1.32, rel=0.03)
    assert df_physical(report, 0)["alpha"] == pytest.approx(0.98, rel=0.03)
    assert df_physical(report, 0)["k_quad"] == pytest.approx(1.305, rel=0.03)
    assert report["model_choice"]["structure"] == "nonlinear"  # paper §4.2
    assert report["model"] == "nonlinear"
    # Refined fit against the truth of Table 5: I_r 1.018, k_rr 1.257.
    assert report["identified_physical"]["alpha"] == pytest.approx(1.018, rel=0.01)
    assert report["identified_physical"]["k_quad"] == pytest.approx(1.257, rel=0.01)
    # Derivative-channel limit of eq. (27), (2/3)(α̃/k̃_rr)(9a1a2 − 10a3)/(a1a3): the paper prints
    # |ψ̇| < 13.4 rad/s for its estimates (α̃/k̃_rr = 0.751); ours have α̃/k̃_rr = 0.810.
    assert report["design"]["rate_limit"] == pytest.approx(13.4 * (1.018 / 1.257) / (0.98 / 1.305), rel=0.02)
    assert report["params_written"]["IPD_YAW_RLIM"] == pytest.approx(report["design"]["rate_limit"], rel=1e-6)
    assert report["verification"]["passed"]


def test_dry_run_writes_nothing(start_sim: Callable[..., SimProcess], observer: Callable[[str], Observer],
                                tmp_path: Path) -> None:
    sim = start_sim("falcon")
    obs = observer(sim.address)
    before = obs.read_param("IPD_YAW_KI")
    report = tune(sim, "falcon", "tune-yaw", tmp_path, "--dry-run")
    assert report["written"] is False and report["params_written"] == {}
    assert report["params_planned"]["IPD_YAW_KI"] > 0
    assert obs.read_param("IPD_YAW_KI") == before
    assert not list(tmp_path.glob("backup-*"))


def test_uplink_delay_is_measured_by_the_override_echo_and_the_fit(start_sim: Callable[..., SimProcess],
                                                                    tmp_path: Path) -> None:
    """A 100 ms uplink (--command-latency-s 0.1): the RC_CHANNELS echo brackets it, the output-error fit finds
    it, and the identification stays right (truth: params/sim/falcon.toml yaw, I_r = 80; the paper's rule
    picks linear, whose k_r absorbs the k_rr term: 300 + (8/3π)·10·X_m·ω ≈ 308 N·m·s)."""
    sim = start_sim("falcon", "--command-latency-s", "0.1")
    report = tune(sim, "falcon", "tune-yaw", tmp_path, "--dry-run")
    for exp in report["experiments"]:
        echo = exp["delay_echo"]
        assert echo is not None and echo["switches"] >= 6
        # applied at the first 2.5 ms physics step from 0.1 s; 1 µs for the millisecond stamps' float sums
        assert echo["lower_s"] - 1e-6 <= 0.1 <= echo["upper_s"] + 1e-6
        assert echo["delay_s"] == pytest.approx(0.1, abs=0.015)
        assert exp["delay_source"] == "fitted"
        assert exp["delay_transport_s"] == pytest.approx(0.1, abs=0.01)
    fs = report["full_scale"]
    assert report["identified"]["alpha"] * fs == pytest.approx(80.0, rel=0.02)
    assert report["identified"]["k_lin"] * fs == pytest.approx(308.0, rel=0.03)
