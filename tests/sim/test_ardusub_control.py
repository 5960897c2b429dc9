"""``--autopilot ardusub``: ArduSub-like cascades in-process on the BlueROV2 Heavy plant, and over MAVLink
(no IPD_* parameters; the era's names). Reference numbers: shared/reference/ardusub-mavlink.md §6, §7."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import pytest

from sim.ardusub_common import sqrt_controller
from sim.ardusub_control import ArduSubDepthHold, ArduSubYawHold
from sim.control import AUTOPILOTS
from sim.params import ParamStore, param_table
from sim.physics import Plant, wrap_pi
from sim.profile import load_profile
from sim.testing import SimProcess
from tests.sim.conftest import Gcs

DT = 1.0 / 400.0


def _values(firmware: str = "4.6") -> dict[str, float]:
    return dict(ParamStore(table=param_table("ardusub", firmware)).values)


def test_sqrt_controller_matches_reference() -> None:
    # §7.1: P 6, a_max 120 °/s² = 2.094 rad/s²: linear below a/P² = 0.058 rad, 90° error → 2.54 rad/s
    a = math.radians(120.0)
    assert sqrt_controller(0.05, 6.0, a, 0.0) == pytest.approx(0.3)
    assert sqrt_controller(math.radians(90.0), 6.0, a, 0.0) == pytest.approx(2.54, abs=0.01)
    assert sqrt_controller(-math.radians(90.0), 6.0, a, 0.0) == pytest.approx(-2.54, abs=0.01)
    assert sqrt_controller(0.001, 6.0, a, 0.01) == pytest.approx(0.006)  # ≤ |e|/dt is not binding here
    assert sqrt_controller(0.001, 600.0, 0.0, 0.01) == pytest.approx(0.1)  # capped at |e|/dt


def _run(params: Mapping[str, float], axis: str, step: float, duration_s: float,
         profile: str = "bluerov2_heavy") -> tuple[list[float], list[float]]:
    """Closed loop at 400 Hz: engage at the start, step the target by ``step``; returns (t, x)."""
    plant = Plant(load_profile(profile), DT)
    hold = ArduSubYawHold("YAW", True, params) if axis == "yaw" else ArduSubDepthHold("Z", False, params)
    m = plant.measure()
    x0 = m.heading_rad if axis == "yaw" else -m.depth_m
    hold.engage(x0, 0.0, 0.0)
    hold.set_target(x0 + step)
    ts, xs = [], []
    u_yaw = u_z = 0.0
    for k in range(round(duration_s / DT)):
        m = plant.measure()
        if axis == "yaw":
            u_yaw = hold.update(m.heading_rad, m.yaw_rate_rad_s, DT)
            xs.append(plant.heading_unwrapped_rad - x0)
        else:
            u_z = hold.update(-m.depth_m, m.climb_m_s, DT)
            xs.append(-plant.depth_m - x0)
        plant.step(u_yaw, u_z)
        ts.append((k + 1) * DT)
    return ts, xs


def test_heading_step_with_defaults_is_sane() -> None:
    step = math.radians(30.0)
    t, x = _run(_values(), "yaw", step, 15.0)
    peak = max(x)
    assert peak < 1.5 * step  # no overshoot blow-up
    # The T200 dead band (±25 µs) and quadratic thrust leave the rate integrator hunting: a small limit
    # cycle around the new heading, bounded and centred on it.
    tail = [v for tv, v in zip(t, x, strict=True) if tv > 5.0]
    assert all(abs(v - step) < math.radians(6.0) for v in tail)
    assert sum(tail) / len(tail) == pytest.approx(step, abs=math.radians(1.5))
    # slew-limited at ATC_SLEW_YAW 60 °/s: the first 0.25 s cannot cover more than 15°
    assert x[round(0.25 / DT)] < math.radians(15.0) + 1e-6


def test_depth_hold_holds_against_the_bias() -> None:
    # BlueROV2 Heavy is 2.3 N buoyant: without control it rises; the hold keeps the depth
    _, x = _run(_values(), "heave", 0.0, 60.0)
    assert max(abs(v) for v in x) < 0.1  # engaged with an empty integrator: a few cm until it takes δ
    assert abs(x[-1]) < 0.01  # the acceleration integrator took the bias


def test_depth_step_with_defaults_is_sane() -> None:
    t, x = _run(_values(), "heave", -1.0, 30.0)  # 1 m down
    assert min(x) > -1.3  # no overshoot blow-up
    tail = [v for tv, v in zip(t, x, strict=True) if tv > 20.0]
    assert all(abs(v + 1.0) < 0.05 for v in tail)


def test_both_eras_are_the_same_controller() -> None:
    p46, p47 = _values("4.6"), _values("4.7")
    assert "PSC_POSZ_P" in p46 and "PSC_D_POS_P" not in p46
    assert p47["PSC_D_ACC_P"] == pytest.approx(0.1 * p46["PSC_ACCZ_P"])
    assert p47["PSC_D_ACC_IMAX"] == pytest.approx(0.001 * p46["PSC_ACCZ_IMAX"])
    _, x46 = _run(p46, "heave", -0.5, 5.0)
    _, x47 = _run(p47, "heave", -0.5, 5.0)
    assert x46 == pytest.approx(x47, abs=1e-6)


def test_heading_hold_wraps_and_integrator_is_bumpless() -> None:
    hold = ArduSubYawHold("YAW", True, _values())
    hold.engage(math.pi - 0.01, 0.0, 0.1)
    assert hold.update(math.pi - 0.01, 0.0, DT) == pytest.approx(0.1, abs=1e-9)  # u continuous at engage
    hold.set_target(-math.pi + 0.05)  # 0.06 rad to starboard across ±π
    u = [hold.update(math.pi - 0.01, 0.0, DT) for _ in range(200)]
    assert u[-1] > 0.1  # turns the short way
    assert wrap_pi(hold.shaped - (math.pi - 0.01)) > 0.0


def test_registry_and_ipd_enable() -> None:
    assert "ardusub" in AUTOPILOTS
    table = param_table("ardusub", "4.7")
    names = {p.name for p in table.defs}
    assert not any(n.startswith("IPD_") for n in names)
    assert {"MAV_GCS_SYSID", "MAV_SYSID", "MAV1_EXTRA1", "PSC_D_POS_P", "PSC_D_ACC_I"} <= names
    assert not {"SYSID_MYGCS", "SR0_EXTRA1", "PSC_POSZ_P"} & names
    store = ParamStore(table=table)
    assert store["SYSID_MYGCS"] == 255 and store.canonical("MAV1_EXTRA1") == "SR0_EXTRA1"


@pytest.mark.parametrize("firmware", ["4.6", "4.7"])
def test_ardusub_mode_over_mavlink(firmware: str, start_sim: Callable[..., SimProcess],
                                   gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--profile", "bluerov2_heavy", "--autopilot", "ardusub", "--firmware", firmware,
                    "--speedup", "5")
    gcs = gcs_factory(sim.address)
    assert gcs.recv("HEARTBEAT", 5) is not None
    assert gcs.read_param("IPD_YAW_KI", timeout=1.0) is None  # a stock ArduSub has no I-PD parameters
    present = ["ATC_ANG_YAW_P", "ATC_RAT_YAW_P"] + (
        ["PSC_POSZ_P", "PSC_ACCZ_P", "SYSID_MYGCS"] if firmware == "4.6" else
        ["PSC_D_POS_P", "PSC_D_ACC_P", "MAV_GCS_SYSID"])
    absent = ["PSC_D_POS_P", "MAV_GCS_SYSID"] if firmware == "4.6" else ["PSC_POSZ_P", "SYSID_MYGCS"]
    for name in present:
        m = gcs.read_param(name)
        assert m is not None, name
    accp = gcs.read_param("PSC_ACCZ_P" if firmware == "4.6" else "PSC_D_ACC_P")
    assert accp.param_value == pytest.approx(0.5 if firmware == "4.6" else 0.05)
    for name in absent:
        assert gcs.read_param(name, timeout=0.5) is None, name
    # set and echo in the era's name; the GCS sysid still gates RC override (MAV_GCS_SYSID on 4.7)
    echo = gcs.set_param("ATC_RAT_YAW_P", 0.2)
    assert echo is not None and echo.param_value == pytest.approx(0.2)
    gcs.command(400, 1)  # arm
    gcs.command(176, 1, 2)  # ALT_HOLD
    hb = gcs.recv("HEARTBEAT", 3, lambda m: m.custom_mode == 2 and m.base_mode & 128)
    assert hb is not None
    first = gcs.recv("GLOBAL_POSITION_INT", 3)
    gcs.drain(3.0)  # 15 s of vehicle time in the depth hold
    later = gcs.recv("GLOBAL_POSITION_INT", 3)
    assert first is not None and later is not None
    assert abs(later.relative_alt - first.relative_alt) < 100  # mm: held against the 2.3 N buoyancy
    gcs.mav.command_long_send(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)  # REQUEST_AUTOPILOT_CAPABILITIES
    ver = gcs.recv("AUTOPILOT_VERSION", 3)
    assert ver is not None and (ver.flight_sw_version >> 16) & 0xFF == (5 if firmware == "4.6" else 7)
