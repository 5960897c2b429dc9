"""The native I-PD hold's thruster-map compensation (IPD_<AXIS>_TDZ/_TEXP/_TREV, docs/contracts.md): the law's
output is a force, the command the map's inverse; the defaults keep the law exactly as it was."""

from __future__ import annotations

import math

import pytest

from sim.control import IpdHold, ThrustCompensation
from sim.params import PARAM_DEFS
from sim.physics import Thruster
from sim.profile import load_profile

T200 = {"TDZ": 25.0 / 400.0, "TEXP": 2.0, "TREV": 0.8}  # params/sim/bluerov2_heavy.toml [yaw.thrusters]


def _params(axis: str = "YAW", **ipd: float) -> dict[str, float]:
    p = {d.name: d.default for d in PARAM_DEFS}
    p.update({f"IPD_{axis}_{k}": v for k, v in ipd.items()})
    return p


def test_defaults_are_the_identity() -> None:
    comp = ThrustCompensation()
    assert comp.identity
    for v in (-1.0, -0.3, 0.0, 1e-6, 0.7, 1.0):
        assert comp.command(v) == v and comp.force(v) == v
    defaults = {d.name: d.default for d in PARAM_DEFS}
    assert {defaults[f"IPD_YAW_{s}"] for s in ("TEXP", "TREV")} == {1.0} and defaults["IPD_Z_TDZ"] == 0.0


def test_inverse_of_the_simulated_t200_map() -> None:
    # the simulator's own thruster (sim/physics.py Thruster) of the BlueROV2 Heavy profile gives back the force
    thruster = Thruster(load_profile("bluerov2_heavy").yaw.thrusters)
    comp = ThrustCompensation(T200["TDZ"], T200["TEXP"], T200["TREV"])
    for v in (0.01, 0.2, 0.5, 1.0, -0.01, -0.3, -0.8):
        assert thruster.static(comp.command(v)) == pytest.approx(v, rel=1e-12)
        assert comp.force(comp.command(v)) == pytest.approx(v, rel=1e-12)
    # a force below what the first command past the dead band gives: the edge of the dead band
    u = comp.command(1e-4)
    assert u > T200["TDZ"] and u == pytest.approx(T200["TDZ"])
    assert comp.command(-1e-4) == pytest.approx(-T200["TDZ"])
    assert comp.command(0.0) == 0.0
    assert comp.force(0.05) == 0.0  # inside the dead band


def test_hold_outputs_the_inverse_and_saturates_in_force() -> None:
    p = _params(KI=0.0, KP=1.0, KD=0.0, **T200)
    hold = IpdHold("YAW", True, p)
    hold.engage(0.0, 0.0, u_prev=0.0)
    # v = −KP·(x − x0) = 0.25 → u = √0.25
    assert hold.update(-0.25, 0.0, 0.01) == pytest.approx(0.5, rel=1e-12)
    # v = −0.4 in reverse: u = −√(0.4/0.8)
    assert hold.update(0.4, 0.0, 0.01) == pytest.approx(-math.sqrt(0.5), rel=1e-12)
    # the reverse force is at most TREV: a demand of −1.5 is the full reverse command
    assert hold.update(1.5, 0.0, 0.01) == -1.0


def test_bumpless_engage_in_force() -> None:
    p = _params(KI=0.5, KP=0.8, KD=0.2, **T200)
    hold = IpdHold("YAW", True, p)
    hold.engage(1.0, 0.0, u_prev=-0.4)
    assert hold.update(1.0, 0.0, 0.0025) == pytest.approx(-0.4, rel=1e-9)


def test_anti_windup_at_the_reverse_force() -> None:
    hold = IpdHold("Z", False, _params("Z", KI=10.0, KP=0.0, KD=0.0, **T200))
    hold.engage(0.0, 0.0, 0.0)
    hold.set_target(-5.0)
    for _ in range(1000):
        assert hold.update(0.0, 0.0, 0.01) >= -1.0
    assert hold.integ >= -T200["TREV"] - 1e-9  # wound to the reverse force at most
    hold.set_target(5.0)
    assert hold.update(0.0, 0.0, 0.01) > -1.0  # comes off the limit at once
