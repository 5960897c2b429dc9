"""The home-vs-origin depth offset from GLOBAL_POSITION_INT and LOCAL_POSITION_NED pairs (link.depth_frame)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from selfosc_mav.link.depth_frame import STALE_S, DepthFrame, origin_alt


def _gpi(t_ms: int, relative_alt_m: float) -> SimpleNamespace:
    return SimpleNamespace(get_type=lambda: "GLOBAL_POSITION_INT", time_boot_ms=t_ms,
                           relative_alt=round(relative_alt_m * 1000.0))


def _lpn(t_ms: int, z_m: float) -> SimpleNamespace:
    return SimpleNamespace(get_type=lambda: "LOCAL_POSITION_NED", time_boot_ms=t_ms, z=z_m)


def test_offset_is_relative_alt_plus_z_at_the_same_vehicle_time() -> None:
    # firmware traces closedloop/defaults (README "Depth measurements"): relative_alt = −z − 0.049 m
    frame = DepthFrame()
    assert frame.offset_m() is None
    for t in range(0, 2000, 100):
        depth = 1.0 + t / 1000.0  # descending at 1 m/s: pairing at different times would be 10 cm off
        frame.add(_gpi(t, -depth))
        frame.add(_lpn(t, depth - 0.049))
    assert frame.offset_m() == pytest.approx(-0.049, abs=0.001)


def test_a_local_position_between_two_global_positions_is_interpolated() -> None:
    frame = DepthFrame()
    frame.add(_gpi(1000, -2.0))
    frame.add(_lpn(1050, 2.05 - 0.1))  # arrives before the GLOBAL_POSITION_INT after it
    assert frame.offset_m() is None
    frame.add(_gpi(1100, -2.1))
    assert frame.offset_m() == pytest.approx(-0.1, abs=0.001)


def test_the_offset_goes_stale_and_a_reboot_forgets_it() -> None:
    frame = DepthFrame()
    frame.add(_gpi(10_000, -1.0))
    frame.add(_lpn(10_000, 0.95))
    assert frame.offset_m() == pytest.approx(-0.05, abs=0.001)
    frame.add(_gpi(10_000 + int(STALE_S * 1000) + 100, -1.0))  # LOCAL_POSITION_NED stopped
    assert frame.offset_m() is None
    frame.add(_lpn(16_000, 0.95))
    frame.add(_gpi(16_000, -1.0))
    assert frame.offset_m() is not None
    frame.add(_gpi(500, -1.0))  # vehicle time went back: a reboot, new home and origin
    assert frame.offset_m() is None


def test_origin_alt_sign() -> None:
    # relative_alt = −z + offset: to make relative_alt −1 m with offset −0.049 m, ask for −z = −0.951 m
    assert origin_alt(-1.0, -0.049) == pytest.approx(-0.951)
    assert origin_alt(-1.0, None) == -1.0
