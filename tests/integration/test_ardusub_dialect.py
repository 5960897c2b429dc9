"""tune-yaw / tune-depth against ``selfosc-sim --autopilot ardusub`` (a stock ArduSub: no IPD_* parameters) on
the BlueROV2 Heavy: the dialect is detected from the parameter names, the mapped ATC_/PSC_ gains are written in
the era's names and read back equal, and the verification step follows the model function more closely than
the same step on ArduSub's default gains (both NISEs measured here, same vehicle, same step).

The 4.6 era runs by default; 4.7 (master names and units) is the same loop with renamed parameters and runs
with ``-m slow`` (each case is ~30 s of wall time).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from selfosc_mav.config import load_profile
from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.base import MODE_ALT_HOLD
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.verify import default_step, verify_step_response
from sim.testing import SimProcess
from tests.integration.conftest import Observer, run_cli

PROFILE = "bluerov2_heavy"
ERAS = [pytest.param("4.6", id="4.6"), pytest.param("4.7", id="4.7", marks=pytest.mark.slow)]


def _dive_and_hold(obs: Observer, depth_m: float = 5.0) -> None:
    """Arm, ALT_HOLD at ``depth_m`` (the vehicle is 2.3 N buoyant and would surface), no GCS failsafe."""
    conn = obs.conn
    conn.mav.param_set_send(1, 1, b"FS_GCS_ENABLE", 0, 2)
    conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    obs.set_mode(MODE_ALT_HOLD)
    obs.wait(lambda m: m.custom_mode == MODE_ALT_HOLD and m.base_mode & 128, "HEARTBEAT", 5.0)
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        conn.mav.set_position_target_global_int_send(0, 1, 1, 6, 0b1111111111111000, 0, 0, -depth_m,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
        msg = obs.wait(lambda m: True, "GLOBAL_POSITION_INT", 2.0)
        if abs(msg.relative_alt / 1000.0 + depth_m) < 0.15:
            return
        time.sleep(0.1)
    raise TimeoutError(f"the vehicle did not reach {depth_m} m in ALT_HOLD")


def _default_nise(address: str, axis: str) -> float:
    """The tune's own verification step, on the gains the vehicle has now (ArduSub's defaults)."""
    profile = load_profile(PROFILE)
    ax = profile.for_axis(axis)
    mf = model_function(ax.model_function, ax.omega0_rad_s)
    link = MavlinkLink.connect(f"udpout:{address}", timeout_s=10.0)
    try:
        link.request_rate("ATTITUDE" if axis == "yaw" else "GLOBAL_POSITION_INT", profile.link.telemetry_rate_hz)
        link.set_mode(MODE_ALT_HOLD)  # and stay there afterwards: the vehicle keeps its depth
        result = verify_step_response(link, axis, mf, default_step(axis), 12.0 / mf.omega0_rad_s,  # type: ignore[arg-type]
                                      threshold=1.0)
    finally:
        link.close()
    return result.nise


def _tune(sim: SimProcess, command: str, out: Path, *extra: str) -> dict[str, Any]:
    report_path = out / f"{command}.json"
    run = run_cli("--connect", f"udpout:{sim.address}", "--profile", PROFILE, command, "--arm", "--quiet",
                  "--verify", "--nise-threshold", "10", "--out", str(out), "--json", str(report_path), *extra,
                  timeout_s=540.0)  # the ArduSub design screens five ω0 on the simulated cascade (under 600 s mark)
    assert run.code == 0, run.stderr + run.stdout
    report: dict[str, Any] = json.loads(report_path.read_text())
    return report


def _check_written(obs: Observer, report: dict[str, Any], expected: set[str]) -> None:
    assert report["written"] and report["verified"]
    assert set(report["params_written"]) >= expected
    assert not any(name.startswith("IPD_") for name in report["params_written"])
    for name, value in report["params_written"].items():
        assert np.float32(obs.read_param(name)) == np.float32(value), name


@pytest.mark.parametrize("era", ERAS)
@pytest.mark.timeout(600)  # the ArduSub design simulates the cascade for five ω0 candidates, then searches one
def test_tune_yaw_writes_atc_gains_closer_to_the_model(era: str, start_sim: Callable[..., SimProcess],
                                                       observer: Callable[[str], Observer],
                                                       tmp_path: Path) -> None:
    sim = start_sim(PROFILE, "--autopilot", "ardusub", "--firmware", era)
    obs = observer(sim.address)
    _dive_and_hold(obs)
    nise_default = _default_nise(sim.address, "yaw")
    report = _tune(sim, "tune-yaw", tmp_path)
    assert report["dialect"] == f"ardusub-{era}"  # detected: no IPD_*, the era's PSC_ name present
    _check_written(obs, report, {"ATC_ANG_YAW_P", "ATC_RAT_YAW_P", "ATC_RAT_YAW_I", "ATC_RAT_YAW_D"})
    mapping = report["dialect_mapping"]
    assert mapping["era"] == era and all(re < 0 for re, _ in mapping["poles"])
    nise_tuned = report["verification"]["nise"]
    print(f"yaw {era}: NISE default gains {nise_default:.3f}, tuned {nise_tuned:.3f} "
          f"(predicted {mapping['nise_predicted']:.3f} / {mapping['nise_defaults']:.3f})")
    assert nise_tuned < nise_default


@pytest.mark.parametrize("era", ERAS)
@pytest.mark.timeout(600)  # the full cascade search at the profile's ω0 (the yaw test above screens five candidates)
def test_tune_depth_writes_psc_gains_closer_to_the_model(era: str, start_sim: Callable[..., SimProcess],
                                                         observer: Callable[[str], Observer],
                                                         tmp_path: Path) -> None:
    sim = start_sim(PROFILE, "--autopilot", "ardusub", "--firmware", era)
    obs = observer(sim.address)
    _dive_and_hold(obs)
    nise_default = _default_nise(sim.address, "heave")
    # The cascade is linear (no |ż|ż channel): the linear I-PD design is what it can represent (the affine
    # controller the two-experiment rule picks for this vehicle needs the quadratic channel).
    # --omega0 0.8 (the profile's): the design maps that model function with the full cascade search and skips the
    # screening of five ω0 on the simulated cascade (alone on this 2-core machine: 41 s → 29 s, CPU 44 s → 28 s).
    # It verifies closer to the model function than the screened choice did (NISE 0.02 vs 0.075). The screening's
    # path through the CLI is the yaw test's above; its choice is tests/unit/test_omega0_cascade.py's.
    report = _tune(sim, "tune-depth", tmp_path, "--structure", "linear", "--omega0", "0.8")
    assert report["dialect"] == f"ardusub-{era}"
    names = ({"PSC_POSZ_P", "PSC_VELZ_P", "PSC_ACCZ_P", "PSC_ACCZ_I", "PSC_ACCZ_D"} if era == "4.6" else
             {"PSC_D_POS_P", "PSC_D_VEL_P", "PSC_D_ACC_P", "PSC_D_ACC_I", "PSC_D_ACC_D"})
    _check_written(obs, report, names)
    mapping = report["dialect_mapping"]
    nise_tuned = report["verification"]["nise"]
    print(f"depth {era}: NISE default gains {nise_default:.3f}, tuned {nise_tuned:.3f} "
          f"(predicted {mapping['nise_predicted']:.3f} / {mapping['nise_defaults']:.3f})")
    assert nise_tuned < nise_default
