"""The native I-PD hold (docs/contracts.md law) in-process and over MAVLink in STABILIZE / ALT_HOLD."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.signal import bessel

from sim.control import IpdHold
from sim.params import PARAM_DEFS
from sim.testing import SimProcess
from tests.sim.conftest import Gcs


def _params(**ipd: float) -> dict[str, float]:
    p = {d.name: d.default for d in PARAM_DEFS}
    p.update(ipd)
    return p


def test_law_bumpless_engage_and_formula() -> None:
    p = _params(IPD_YAW_KI=0.5, IPD_YAW_KP=0.8, IPD_YAW_KD=0.2, IPD_YAW_KNL=0.1, IPD_YAW_RLIM=0.5,
                IPD_YAW_FF=0.05)
    hold = IpdHold("YAW", True, p)
    hold.engage(1.0, 0.3, u_prev=0.25)
    assert hold.update(1.0, 0.3, 0.0025) == pytest.approx(0.25, abs=1e-12)
    # u = KI∫e − KP(x − x0) − KD ẋ + KNL·min(|ẋ|, RLIM)·ẋ + FF with a new target
    hold.set_target(1.2)
    integ0 = hold.integ
    u = hold.update(1.1, 0.8, 0.01)
    e = 1.2 - 1.1
    expected = integ0 + 0.5 * e * 0.01 - 0.8 * 0.1 - 0.2 * 0.8 + 0.1 * 0.5 * 0.8 + 0.05
    assert u == pytest.approx(expected, rel=1e-12)


def test_heading_wraps_and_unwraps() -> None:
    hold = IpdHold("YAW", True, _params(IPD_YAW_KI=0.0, IPD_YAW_KP=1.0, IPD_YAW_KD=0.0))
    hold.engage(math.pi - 0.05, 0.0, 0.0)
    # crossing ±π: P acts on the unwrapped change (+0.1 rad), not on a 2π jump
    assert hold.update(-math.pi + 0.05, 0.0, 0.01) == pytest.approx(-0.1, abs=1e-9)


def test_anti_windup() -> None:
    hold = IpdHold("Z", False, _params(IPD_Z_KI=10.0, IPD_Z_KP=0.0, IPD_Z_KD=0.0))
    hold.engage(0.0, 0.0, 0.0)
    hold.set_target(5.0)
    for _ in range(1000):
        assert hold.update(0.0, 0.0, 0.01) <= 1.0
    hold.set_target(-5.0)
    us = [hold.update(0.0, 0.0, 0.01) for _ in range(5)]
    assert us[-1] < 1.0  # comes off the limit at once: the integrator did not wind up


def _bessel(w0: float) -> tuple[float, float, float]:
    _, a = bessel(3, w0, norm="phase", analog=True)
    a = np.asarray(a) / a[-1]
    return float(a[0]), float(a[1]), float(a[2])


def test_heading_and_depth_hold_over_mavlink(start_sim: Callable[..., SimProcess],
                                             gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--profile", "falcon", "--speedup", "10")
    gcs = gcs_factory(sim.address)
    # paper design (eqs. 10, 13) from the true FALCON models, Bessel ω0 = 1.5 (yaw) / 0.8 (heave)
    a3, a2, a1 = _bessel(1.5)
    yaw = {"KI": 80 / a3 / 600, "KP": a1 * 80 / a3 / 600, "KD": (a2 * 80 / a3 - 300) / 600}
    a3, a2, a1 = _bessel(0.8)
    heave = {"KI": 130 / a3 / 400, "KP": a1 * 130 / a3 / 400, "KD": (a2 * 130 / a3 - 200) / 400, "FF": 10 / 400}
    for k, v in yaw.items():
        assert gcs.set_param(f"IPD_YAW_{k}", v) is not None
    for k, v in heave.items():
        assert gcs.set_param(f"IPD_Z_{k}", v) is not None
    assert gcs.set_rate(30, 20).result == 0
    assert gcs.set_rate(33, 20).result == 0
    assert gcs.command(176, 1, 2).result == 0  # ALT_HOLD
    assert gcs.command(400, 1).result == 0
    start = gcs.recv("GLOBAL_POSITION_INT", 2)
    gcs.recv("ATTITUDE", 1.0)
    gcs.drain(0.1)  # 250 ms (vehicle) centred sticks: holds engage
    q = [math.cos(math.radians(45) / 2), 0.0, 0.0, math.sin(math.radians(45) / 2)]
    gcs.mav.set_attitude_target_send(0, 1, 1, 64 | 7, q, 0, 0, 0, 0.5)
    gcs.mav.set_position_target_global_int_send(0, 1, 1, 6, 0b110111111000, 0, 0, -7.0, 0, 0, 0, 0, 0, 0, 0, 0)
    peak = 0.0
    att = gpi = None
    t_end = None
    while True:
        m = gcs.recv(["ATTITUDE", "GLOBAL_POSITION_INT"], 2)
        assert m is not None
        if m.get_type() == "ATTITUDE":
            att = m
            peak = max(peak, math.degrees(m.yaw))
            t_end = t_end or m.time_boot_ms + 15000
            if m.time_boot_ms > t_end:
                break
        else:
            gpi = m
    assert start.relative_alt == pytest.approx(-5000, abs=100)
    assert math.degrees(att.yaw) == pytest.approx(45, abs=0.5)
    assert peak < 45 * 1.05  # Bessel: almost no overshoot
    assert gpi.relative_alt / 1000 == pytest.approx(-7.0, abs=0.05)
