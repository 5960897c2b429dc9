"""Physical units only where they are physical (selfosc_mav.results: Identification.physical_caveat, assemble).

A plant identified in a thruster map's force units (full forward command = 1) times the full-scale force is in
newtons when the map's shape is known: declared by the profile, or a measured exponent that is a physical law.
A two-amplitude exponent between the laws is not a known curve: no physical values, and a note says why.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from selfosc_mav.analysis import analyze_record
from selfosc_mav.config import VehicleProfile, load_profile
from selfosc_mav.ident.relay import RelaySettings
from selfosc_mav.report import human_summary
from selfosc_mav.results import TuneResult
from selfosc_mav.tune import TuneOptions, identify_and_design
from tests.unit.test_refine_pipeline import _loop_record

# BlueROV2 heave (params/sim/bluerov2_heavy.toml): 160 N full scale, quadratic drag only
FULL_SCALE = 160.0
ALPHA, K_QUAD = (13.5 + 18.69) / FULL_SCALE, 250.0 / FULL_SCALE


def _profile(declared: bool) -> VehicleProfile:
    profile = load_profile("bluerov2_heavy")
    heave = profile.heave.model_copy(update={"full_scale": FULL_SCALE,
                                             "thrusters": profile.heave.thrusters if declared else None})
    return profile.model_copy(update={"heave": heave})


def _report(profile: VehicleProfile, exponent: float) -> TuneResult:
    """Two relay experiments on the force-unit plant behind a symmetric map f = u|u|^(p−1): each sees
    (α, k_xx)/K(C) with K(C) = C^(p−1) (ident/input_gain.py)."""
    exps = []
    for seed, relay in ((11, RelaySettings(0.1, 0.4)), (12, RelaySettings(0.1, 0.25))):
        gain = relay.amplitude ** (exponent - 1.0)
        record = _loop_record("heave", (ALPHA / gain, 0.0, K_QUAD / gain), relay, noise=0.002, seed=seed,
                              t_end_s=40.0)
        exps.append(analyze_record(record, profile.heave))
    report, _, _ = identify_and_design("heave", profile, exps, TuneOptions(axis="heave", out_dir=Path(".")), "ipd")
    return report


def test_a_known_map_makes_the_force_units_physical() -> None:
    report = _report(_profile(declared=True), exponent=2.0)
    assert report.actuator is not None and report.actuator.exponent == 2.0
    assert report.identified_physical is not None
    assert report.identified_physical.alpha == pytest.approx(13.5 + 18.69, rel=0.03)  # kg: mass + added mass
    assert report.identified_physical.k_quad == pytest.approx(250.0, rel=0.05)  # N·s²/m²
    summary = human_summary(report)
    assert "thrusters (identified): f = sign(u)·|u|^2 past" in summary and "(force units)" in summary


def test_an_exponent_between_the_laws_gives_no_physical_values_and_says_why() -> None:
    report = _report(_profile(declared=False), exponent=1.5)
    assert report.actuator is not None and report.actuator.exponent == pytest.approx(1.5, abs=0.1)
    assert report.identified_physical is None and report.design_physical is None
    assert report.full_scale == FULL_SCALE
    assert any(n.startswith("no physical units: the thrust exponent p 1.5") for n in report.notes), report.notes
