"""Vehicle profiles: bundled ones load, bad ones fail naming the key and the file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from selfosc_mav.config import bundled_profiles, load_profile
from selfosc_mav.errors import ConfigError

MINIMAL = """
name = "test"
[yaw]
omega0_rad_s = 1.5
full_scale = 600.0
experiments = [{ hysteresis = 10.0, amplitude_physical = 300.0 }]
[heave]
omega0_rad_s = 0.8
experiments = [{ hysteresis = 0.5, amplitude = 0.5 }]
"""


def test_bundled_profiles_load() -> None:
    names = bundled_profiles()
    assert {"falcon", "videoray", "bluerov2_heavy"} <= set(names)
    for name in names:
        assert load_profile(name).name == name


def test_falcon_relay_settings_are_the_papers() -> None:
    falcon = load_profile("falcon")
    # Paper Table 2: x_a = 10°, 20°, C = 300 N·m; full scale 600 N·m gives C = 0.5 normalized.
    assert [falcon.yaw.relay_amplitude(s) for s in falcon.yaw.experiments] == [0.5, 0.5]
    assert falcon.yaw.hysteresis_si(falcon.yaw.experiments[1]) == pytest.approx(math.radians(20.0))
    # Paper Table 4: x_a = 0.5 m, C = 200 N and 100 N over 400 N full scale.
    assert [falcon.heave.relay_amplitude(s) for s in falcon.heave.experiments] == [0.5, 0.25]


def test_unknown_key_names_key_and_file(tmp_path: Path) -> None:
    path = tmp_path / "typo.toml"
    path.write_text(MINIMAL.replace("omega0_rad_s = 1.5", "omega0_rad_s = 1.5\nomgea0 = 2"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"typo\.toml.*unknown key 'yaw\.omgea0'"):
        load_profile(path)


def test_bad_value_names_value(tmp_path: Path) -> None:
    path = tmp_path / "neg.toml"
    path.write_text(MINIMAL.replace("omega0_rad_s = 0.8", "omega0_rad_s = -0.8"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"heave\.omega0_rad_s.*-0\.8"):
        load_profile(path)


def test_physical_amplitude_needs_full_scale(tmp_path: Path) -> None:
    path = tmp_path / "nofs.toml"
    path.write_text(MINIMAL.replace("full_scale = 600.0\n", ""), encoding="utf-8")
    with pytest.raises(ConfigError, match="no full_scale"):
        load_profile(path)


def test_unknown_profile_name_lists_bundled() -> None:
    with pytest.raises(ConfigError, match=r"unknown vehicle profile 'nope'.*falcon"):
        load_profile("nope")


def test_not_toml(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("name = \n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad\.toml is not valid TOML"):
        load_profile(path)
