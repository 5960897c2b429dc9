"""ω0 "auto" through the tune pipeline (tune.design_for, issue 13): chosen for the identified plant, the report
says which and why; a fixed ω0 leaves the report as it was. And the ``--omega0`` option's parsing."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from selfosc_mav.cli_options import TuneCommandOptions, omega0_arg, validate_options
from selfosc_mav.config import load_profile
from selfosc_mav.errors import ConfigError
from selfosc_mav.tune import TuneOptions, tune
from tests.unit.test_tune_pipeline import falcon_link


def test_auto_omega0_is_chosen_and_reported(tmp_path: Path) -> None:
    outcome = tune(
        falcon_link(),
        load_profile("falcon"),
        TuneOptions(axis="yaw", out_dir=tmp_path, omega0_rad_s="auto", dry_run=True),
    )
    design = outcome.report.design
    choice = design.omega0_choice
    assert choice is not None and choice.feasible
    assert design.model.omega0_rad_s == choice.omega0_rad_s
    # FALCON yaw in command units (tests/unit/test_tune_pipeline.py falcon_link: α 80, k_x 300 behind 600 N·m):
    # condition (23) with its margin sets a lower bound; the fake's loop has almost no delay (1.4 ms), so the 30°
    # step's force is what stops ω0 (at 5.5 rad/s): 80 % of the full command at its peak
    assert choice.stability_min_rad_s is not None and choice.stability_min_rad_s < choice.omega0_rad_s
    assert choice.limited_by == "saturation" and design.stable
    assert max(choice.peak_force) == pytest.approx(0.8, rel=1e-3)
    assert any(n.startswith("omega0") and "chosen automatically" in n for n in design.notes)
    assert any(n.startswith("hysteresis: at least 5 sigma") for n in design.notes)
    saved = json.loads(outcome.report_path.read_text())
    assert saved["design"]["omega0_choice"]["limited_by"] == choice.limited_by
    assert saved["design"]["model"]["omega0"] == pytest.approx(choice.omega0_rad_s)


def test_fixed_omega0_has_no_choice_in_the_report(tmp_path: Path) -> None:
    outcome = tune(falcon_link(), load_profile("falcon"), TuneOptions(axis="yaw", out_dir=tmp_path, dry_run=True))
    assert outcome.report.design.omega0_choice is None
    assert "omega0_choice" not in json.loads(outcome.report_path.read_text())["design"]


def test_omega0_option() -> None:
    assert omega0_arg("auto") == "auto" and omega0_arg("AUTO") == "auto" and omega0_arg("1.5") == 1.5
    with pytest.raises(argparse.ArgumentTypeError, match="'fast'"):
        omega0_arg("fast")
    ok = validate_options(TuneCommandOptions, argparse.Namespace(omega0="auto"))
    assert ok.omega0 == "auto"  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"^--omega0 1000: must be less than or equal to 100 \(rad/s"):
        validate_options(TuneCommandOptions, argparse.Namespace(omega0=1000.0))


def test_profile_accepts_auto(tmp_path: Path) -> None:
    from selfosc_mav.config import PROFILE_DIR

    text = (PROFILE_DIR / "bluerov2_heavy.toml").read_text()
    assert "omega0_rad_s = 1.0" in text
    path = tmp_path / "auto.toml"
    path.write_text(text.replace("omega0_rad_s = 1.0", 'omega0_rad_s = "auto"'))
    assert load_profile(str(path)).yaw.omega0_rad_s == "auto"
    path.write_text(text.replace("omega0_rad_s = 1.0", 'omega0_rad_s = "fast"'))
    with pytest.raises(ConfigError, match=r"yaw\.omega0_rad_s.*'fast'"):
        load_profile(str(path))
