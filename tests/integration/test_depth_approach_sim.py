"""Over real UDP against the lock-step simulator: a depth experiment 5 m below its setpoint is first taken there by
the vehicle's own ALT_HOLD (issue 13), then runs its relay from the setpoint in MANUAL."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import pytest

from selfosc_mav.analysis import experiment_plans
from selfosc_mav.config import load_profile
from selfosc_mav.experiment.approach import APPROACH_TOL_M, approach_timeout_s
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.link.base import MODE_MANUAL
from selfosc_mav.link.mavlink import MavlinkLink
from sim.pytest_plugin import SimFactory
from tests.integration.conftest import ROOT


def test_falcon_heave_starts_its_relay_at_the_setpoint(selfosc_sim: SimFactory, tmp_path: Path) -> None:
    text = (ROOT / "params/sim/falcon.toml").read_text()
    text, n = re.subn(r"initial_depth_m = [0-9.]+", "initial_depth_m = 10.0", text)
    assert n == 1
    (tmp_path / "falcon-deep.toml").write_text(text)
    sim = selfosc_sim("--profile", str(tmp_path / "falcon-deep.toml"), lockstep=True, speedup=20)
    link = MavlinkLink.connect(f"udpout:{sim.address}", timeout_s=10.0)
    try:
        # the profile's default start ("band") would oscillate at 10 m: the setpoint policy is what is tested here
        plan = replace(experiment_plans(load_profile("falcon"), "heave", arm=True)[0],  # type: ignore[arg-type]
                       depth_start="setpoint")
        record = RelayExperiment(link, plan, tmp_path / "exp1.record.json").run().record
        mode = link.status().custom_mode
    finally:
        link.close()
    assert record.outcome == "complete"
    assert record.approach_s is not None and record.approach_s < approach_timeout_s(20.0, plan.max_duration_s)
    assert "reached it" in record.notes[0], record.notes
    # the settle (2 s at zero thrust: FALCON sinks at ≈ 5 cm/s, paper Table 3 δ = 10 N) starts inside the band
    assert -record.value[0] == pytest.approx(5.0, abs=APPROACH_TOL_M + 0.05)
    assert mode == MODE_MANUAL  # the relay ran in MANUAL; the mode found (MANUAL) is kept
