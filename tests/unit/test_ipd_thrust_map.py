"""The I-PD design through a thruster map (issue 13): gains in the map's force units, the ``ipd`` dialect's
TDZ/TEXP/TREV parameters, the companion's controller sending the map's inverse (docs/contracts.md)."""

from __future__ import annotations

import math

import pytest

from selfosc_mav.axes import Axis
from selfosc_mav.design.controller import IPDController
from selfosc_mav.design.dialects import (
    compensation_values,
    dialect_parameters,
    ipd_parameter_names,
    ipd_parameters,
    without_compensation,
)
from selfosc_mav.design.ipd import IPDDesign, design_ipd
from selfosc_mav.design.model_function import model_function
from selfosc_mav.ident.actuator import LINEAR, ThrusterMap

#: params/sim/bluerov2_heavy.toml [yaw.thrusters]: 25 µs of 400 µs, u|u|, reverse 0.8.
T200 = ThrusterMap(dead_band=25.0 / 400.0, exponent=2.0, reverse_ratio=0.8, lag_s=0.1, source="profile")
#: The same profile's yaw truth in force units: (I + added) / full scale, k_rr / full scale (0.5915, 1.50, 28 N·m).
YAW = {"alpha": 0.5915 / 28.0, "k_lin": 0.0, "k_quad": 1.50 / 28.0, "delta": 0.0}


def _design(actuator: ThrusterMap | None) -> IPDDesign:
    return design_ipd(structure="nonlinear", model_fn=model_function("bessel", 1.0), actuator=actuator, **YAW)


def test_gains_are_the_same_equations_and_the_map_is_kept() -> None:
    plain, mapped = _design(None), _design(T200)
    assert (mapped.KI, mapped.KP, mapped.KD, mapped.k_nl) == (plain.KI, plain.KP, plain.KD, plain.k_nl)
    assert mapped.actuator == T200 and plain.actuator is None
    assert any("force units" in n for n in mapped.notes)
    assert "actuator" not in plain.model_dump()  # today's report is unchanged without a map
    assert mapped.model_dump()["actuator"]["exponent"] == 2.0


def test_ipd_dialect_writes_the_map_after_the_gains() -> None:
    params, mapping = dialect_parameters("yaw", "ipd", _design(T200))
    assert mapping is None
    assert list(params) == [*ipd_parameter_names("yaw"), "IPD_YAW_TDZ", "IPD_YAW_TEXP", "IPD_YAW_TREV"]
    assert params["IPD_YAW_TDZ"] == 0.0625 and params["IPD_YAW_TEXP"] == 2.0 and params["IPD_YAW_TREV"] == 0.8
    # the keyword wins over the design's own map; heave has its own names
    other = ThrusterMap(dead_band=0.05, exponent=1.5, source="identified")
    assert ipd_parameters("heave", _design(T200), other)["IPD_Z_TEXP"] == 1.5


def test_no_map_or_an_assumed_linear_one_writes_only_the_gains() -> None:
    assert list(ipd_parameters("yaw", _design(None))) == ipd_parameter_names("yaw")
    assert compensation_values("yaw", LINEAR) == {}
    # a linear map that was identified puts the identity back over an earlier compensation
    assert compensation_values("yaw", ThrusterMap(source="identified")) == {
        "IPD_YAW_TDZ": 0.0,
        "IPD_YAW_TEXP": 1.0,
        "IPD_YAW_TREV": 1.0,
    }


def test_without_compensation_for_an_older_vehicle() -> None:
    params = ipd_parameters("yaw", _design(T200))
    kept, note = without_compensation("yaw", params)
    assert list(kept) == ipd_parameter_names("yaw")
    assert note is not None and "IPD_YAW_TDZ" in note and "force units" in note
    assert without_compensation("yaw", kept) == (kept, None)


def test_controller_sends_the_inverse_and_saturates_in_force() -> None:
    c = IPDController(0.0, 1.0, 0.0, actuator=T200)
    c.reset(0.0, u0=0.0)
    assert c.update(-0.25, 0.0, 0.0, 0.01) == pytest.approx(0.5)  # force 0.25 → √0.25
    assert T200.force(c.update(0.3, 0.0, 0.0, 0.01)) == pytest.approx(-0.3)
    assert c.update(5.0, 0.0, 0.0, 0.01) == -1.0 and c.last_output == pytest.approx(-0.8)  # reverse force 0.8
    c.reset(0.0, u0=-0.5)  # bumpless in force: the command comes back unchanged
    assert c.update(0.0, 0.0, 0.0, 0.01) == pytest.approx(-0.5)
    assert c.integral_term == pytest.approx(T200.force(-0.5))
    first = IPDController(0.0, 1.0, 0.0, feedforward=0.1, actuator=T200)
    assert first.update(0.0, 0.0, 0.0, 0.01) == pytest.approx(math.sqrt(0.1))  # first call: force = FF


def test_transaction_drops_the_map_on_a_vehicle_without_it() -> None:
    # the fake vehicle's table (tests/support/fake_link.py) is an older one: IPD_* gains, no TDZ/TEXP/TREV
    from selfosc_mav.transaction import drop_absent_compensation
    from tests.support.fake_link import FakeLink

    planned = ipd_parameters("yaw", _design(T200))
    old = FakeLink()
    kept, note = drop_absent_compensation(old, Axis.YAW, planned, 5.0)
    assert list(kept) == ipd_parameter_names("yaw") and note is not None and "not compensated" in note
    new = FakeLink(params={**old.params, "IPD_YAW_TDZ": 0.0, "IPD_YAW_TEXP": 1.0, "IPD_YAW_TREV": 1.0})
    assert drop_absent_compensation(new, Axis.YAW, planned, 5.0) == (planned, None)
    gains_only = ipd_parameters("yaw", _design(None))
    assert drop_absent_compensation(old, Axis.YAW, gains_only, 5.0) == (gains_only, None)


def test_a_design_without_map_resets_an_earlier_compensation() -> None:
    from selfosc_mav.transaction import drop_absent_compensation
    from tests.support.fake_link import FakeLink

    gains_only = ipd_parameters("yaw", _design(None))
    earlier = FakeLink(params={**FakeLink().params, "IPD_YAW_TDZ": 0.0625, "IPD_YAW_TEXP": 2.0, "IPD_YAW_TREV": 0.8})
    planned, note = drop_absent_compensation(earlier, Axis.YAW, gains_only, 5.0)
    assert planned == {**gains_only, "IPD_YAW_TDZ": 0.0, "IPD_YAW_TEXP": 1.0, "IPD_YAW_TREV": 1.0}
    assert note is not None and "IPD_YAW_TEXP=2" in note and "set back to linear" in note
    linear = FakeLink(params={**FakeLink().params, "IPD_YAW_TDZ": 0.0, "IPD_YAW_TEXP": 1.0, "IPD_YAW_TREV": 1.0})
    assert drop_absent_compensation(linear, Axis.YAW, gains_only, 5.0) == (gains_only, None)
    ardusub = {"ATC_ANG_YAW_P": 6.0}
    assert drop_absent_compensation(earlier, Axis.YAW, ardusub, 5.0) == (ardusub, None)
