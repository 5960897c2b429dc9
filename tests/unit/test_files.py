"""Atomic writes, never-overwritten backups, parameter files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from selfosc_mav.errors import ConfigError
from selfosc_mav.files import write_atomic, write_new
from selfosc_mav.paramfile import format_params, parse_params, read_params


def test_write_atomic_replaces_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "report.json"
    write_atomic(target, "one")
    write_atomic(target, "two")
    assert target.read_text() == "two"
    assert [p.name for p in target.parent.iterdir()] == ["report.json"]


def test_write_new_never_overwrites(tmp_path: Path) -> None:
    first = write_new(tmp_path / "backup.parm", "original")
    second = write_new(tmp_path / "backup.parm", "later")
    third = write_new(tmp_path / "backup.parm", "latest")
    assert first.read_text() == "original"
    assert (second.name, third.name) == ("backup-1.parm", "backup-2.parm")
    assert second.read_text() == "later"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["backup-1.parm", "backup-2.parm", "backup.parm"]


def test_param_file_round_trips_float32_values() -> None:
    values = {"IPD_YAW_KI": float(np.float32(0.1234567)), "SYSID_MYGCS": 255.0, "IPD_YAW_FF": -0.015625}
    text = format_params(values, header="tuned by selfosc-mav")
    assert text.startswith("# tuned by selfosc-mav\n")
    back = parse_params(text, "mem")
    assert back.keys() == values.keys()
    # 9 significant digits make every float32 round-trip exactly: that is what the vehicle stores.
    for name, value in values.items():
        assert np.float32(back[name]) == np.float32(value)


def test_param_file_reads_mission_planner_commas(tmp_path: Path) -> None:
    path = tmp_path / "mp.param"
    path.write_text("ATC_ANG_YAW_P,6\n# comment\nATC_RAT_YAW_P,0.18  # inline\n")
    assert read_params(path) == {"ATC_ANG_YAW_P": 6.0, "ATC_RAT_YAW_P": 0.18}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("IPD_YAW_KI abc\n", r"mem:1: value 'abc' of IPD_YAW_KI"),
        ("IPD_YAW_KI nan\n", r"mem:1: value of IPD_YAW_KI is nan"),
        ("lowercase 1\n", r"mem:1: 'lowercase' is not a MAVLink parameter name"),
        ("A 1\nA 2\n", r"mem:2: A is given twice"),
        ("LONELY\n", r"mem:1: expected 'NAME VALUE'"),
    ],
)
def test_bad_param_file_lines_are_named(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_params(text, "mem")
