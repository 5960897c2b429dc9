"""Issue 10 item 7: every number of a vehicle profile is finite and in its documented range; a bad one is refused
naming the key and the file (bounds in selfosc_mav/config.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from selfosc_mav.config import load_profile
from selfosc_mav.errors import ConfigError

BASE = """\
name = "test"
dialect = "auto"
[link]
telemetry_rate_hz = 100.0
min_rate_fraction = 0.8
link_timeout_s = 3.0
echo_rate_hz = 50.0
[yaw]
channel = 4
full_scale = 600.0
omega0_rad_s = 1.5
max_excursion_deg = 90.0
settle_s = 2.0
max_duration_s = 60.0
min_cycles = 4
discard_cycles = 1
steady_tol = 0.05
evidence_min_cycles = 3
evidence_rel_std = 0.01
max_cycles = 6
experiments = [{ hysteresis = 10.0, amplitude_physical = 300.0 }]
[heave]
channel = 3
omega0_rad_s = 0.8
min_depth_m = 1.0
max_depth_m = 30.0
setpoint_depth_m = 5.0
max_duration_s = 120.0
experiments = [{ hysteresis = 0.5, amplitude = 0.5 }]
"""


def _with(section: str, key: str, value: str) -> str:
    """BASE with ``key = value`` in ``[section]`` (top level for section "")."""
    out, current, done = [], "", False
    for line in BASE.splitlines():
        if line.startswith("["):
            current = line.strip("[]")
        if current == section and line.split(" = ")[0] == key:
            line, done = f"{key} = {value}", True
        out.append(line)
    assert done, (section, key)
    return "\n".join(out) + "\n"


def test_base_profile_loads(tmp_path: Path) -> None:
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    assert load_profile(path).heave.max_duration_s == 120.0


#: (section, key, bad value as TOML, what the message must name).
BAD = [
    ("heave", "max_duration_s", "inf", "heave.max_duration_s"),      # issue 10: passed unchecked
    ("yaw", "max_duration_s", "nan", "yaw.max_duration_s"),
    ("yaw", "max_duration_s", "7200.0", "yaw.max_duration_s"),       # at most 1 h
    ("yaw", "omega0_rad_s", "nan", "yaw.omega0_rad_s"),
    ("yaw", "omega0_rad_s", "inf", "yaw.omega0_rad_s"),
    ("heave", "omega0_rad_s", "0.0", "heave.omega0_rad_s"),
    ("yaw", "omega0_rad_s", "500.0", "yaw.omega0_rad_s"),            # (0, 100] rad/s
    ("yaw", "settle_s", "-1.0", "yaw.settle_s"),
    ("yaw", "settle_s", "inf", "yaw.settle_s"),
    ("yaw", "full_scale", "inf", "yaw.full_scale"),
    ("yaw", "full_scale", "-600.0", "yaw.full_scale"),
    ("yaw", "max_excursion_deg", "nan", "yaw.max_excursion_deg"),
    ("yaw", "max_excursion_deg", "200.0", "yaw.max_excursion_deg"),  # at most 180°
    ("yaw", "channel", "0", "yaw.channel"),
    ("yaw", "channel", "19", "yaw.channel"),                          # RC channels 1..18
    ("yaw", "min_cycles", "1", "yaw.min_cycles"),
    ("yaw", "min_cycles", "1000", "yaw.min_cycles"),
    ("yaw", "discard_cycles", "-1", "yaw.discard_cycles"),
    ("yaw", "steady_tol", "nan", "yaw.steady_tol"),
    ("yaw", "steady_tol", "1.0", "yaw.steady_tol"),
    ("yaw", "evidence_rel_std", "inf", "yaw.evidence_rel_std"),
    ("yaw", "max_cycles", "0", "yaw.max_cycles"),
    ("yaw", "experiments", "[{ hysteresis = inf, amplitude = 0.5 }]", "yaw.experiments.0.hysteresis"),
    ("yaw", "experiments", "[{ hysteresis = 10.0, amplitude = nan }]", "yaw.experiments.0.amplitude"),
    ("yaw", "experiments", "[{ hysteresis = 10.0, amplitude = 1.5 }]", "yaw.experiments.0.amplitude"),
    ("yaw", "experiments", "[{ hysteresis = 10.0, amplitude_physical = inf }]",
     "yaw.experiments.0.amplitude_physical"),
    ("yaw", "experiments", "[{ hysteresis = 95.0, amplitude = 0.5 }]", "yaw.experiments.0.hysteresis"),  # <= 90
    ("yaw", "experiments", "[]", "yaw.experiments"),
    ("heave", "min_depth_m", "-1.0", "heave.min_depth_m"),
    ("heave", "max_depth_m", "inf", "heave.max_depth_m"),
    ("heave", "max_depth_m", "20000.0", "heave.max_depth_m"),        # at most 11 000 m
    ("heave", "setpoint_depth_m", "nan", "heave.setpoint_depth_m"),
    ("heave", "setpoint_depth_m", "40.0", "setpoint_depth_m 40.0 is outside"),
    ("link", "telemetry_rate_hz", "inf", "link.telemetry_rate_hz"),
    ("link", "telemetry_rate_hz", "0.5", "link.telemetry_rate_hz"),  # [1, 1000] Hz
    ("link", "telemetry_rate_hz", "5000.0", "link.telemetry_rate_hz"),
    ("link", "min_rate_fraction", "nan", "link.min_rate_fraction"),
    ("link", "link_timeout_s", "inf", "link.link_timeout_s"),
    ("link", "link_timeout_s", "0.0", "link.link_timeout_s"),
    ("link", "link_timeout_s", "600.0", "link.link_timeout_s"),      # at most 60 s
    ("link", "echo_rate_hz", "nan", "link.echo_rate_hz"),
    ("", "dialect", '"px4"', "dialect"),
    ("", "name", '"../../etc/x"', "name"),                          # becomes part of backup file names
    ("", "name", '""', "name"),
]


@pytest.mark.parametrize(("section", "key", "value", "named"), BAD)
def test_bad_profile_value_names_key_and_file(tmp_path: Path, section: str, key: str, value: str,
                                              named: str) -> None:
    path = tmp_path / "bad-profile.toml"
    path.write_text(_with(section, key, value))
    with pytest.raises(ConfigError) as info:
        load_profile(path)
    message = str(info.value)
    assert "bad-profile.toml" in message
    assert named in message


def test_infinite_duration_message_is_readable(tmp_path: Path) -> None:
    path = tmp_path / "forever.toml"
    path.write_text(_with("heave", "max_duration_s", "inf"))
    with pytest.raises(ConfigError, match=r"forever\.toml: heave\.max_duration_s: Input should be a finite number "
                                          r"\(got inf\)$"):
        load_profile(path)
