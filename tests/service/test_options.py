"""The API's run options are the tune commands' options: same names, same bounds, same TuneOptions."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pydantic import ValidationError

from selfosc_mav.axes import Axis
from selfosc_mav.cli_options import GlobalOptions, TuneCommandOptions
from selfosc_mav.config import load_profile
from selfosc_mav.errors import ConfigError
from selfosc_mav.service.options import CLI_ONLY, RunOptions, parse_axis, parse_request


def test_the_fields_are_the_tune_commands_fields() -> None:
    cli = set(TuneCommandOptions.model_fields) - set(GlobalOptions.model_fields) - CLI_ONLY
    assert set(RunOptions.model_fields) == cli
    for name in RunOptions.model_fields:  # same defaults and bounds (the metadata carries gt/le)
        ours, theirs = RunOptions.model_fields[name], TuneCommandOptions.model_fields[name]
        assert ours.default == theirs.default, name
        assert ours.metadata == theirs.metadata, name


def test_tune_options_are_built_as_the_cli_builds_them(tmp_path: Path) -> None:
    options = RunOptions(dry_run=True, verify=True, verify_step=20.0, omega0=1.5, extra_delay_ms=40.0,
                         telemetry_rate=100.0, dialect="ipd", model_function="butterworth")
    tune = options.tune_options(Axis.YAW, tmp_path, load_profile("falcon"))
    assert tune.axis == Axis.YAW and tune.out_dir == tmp_path and tune.dry_run and tune.verify
    assert tune.verify_step == pytest.approx(math.radians(20.0))  # degrees at the edge, radians inside
    assert tune.extra_delay_s == pytest.approx(0.04)
    assert tune.omega0_rad_s == 1.5 and tune.telemetry_rate_hz == 100.0
    assert tune.dialect == "ipd" and tune.model_function == "butterworth"


def test_a_step_the_envelope_cannot_hold_is_refused_before_anything_moves(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--verify-step 500"):
        RunOptions(verify=True, verify_step=500.0).tune_options(Axis.YAW, tmp_path, load_profile("falcon"))


@pytest.mark.parametrize("bad", [{"omega0": 0}, {"omega0": math.nan}, {"nise_threshold": 0},
                                 {"telemetry_rate": 0.5}, {"extra_delay_ms": -1}, {"structure": "cubic"},
                                 {"estimator": "magic"}, {"unknown": 1}, {"dry_run": "maybe"}])
def test_bad_values_are_refused(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        RunOptions.model_validate(bad)


def test_axis_names() -> None:
    assert parse_axis("yaw") == Axis.YAW and parse_axis("depth") == Axis.HEAVE
    with pytest.raises(ConfigError, match="'roll'"):
        parse_axis("roll")


def test_request_bodies() -> None:
    axis, options = parse_request({"axis": "depth", "options": {"dry_run": True}})
    assert axis == "heave" and options.model_dump()["dry_run"] is True
    for body, named in (([], "the body"), ({"axis": "yaw", "options": 3}, "options 3"),
                        ({"axis": None}, "axis None"), ({"axis": "yaw", "x": 1}, "x: unknown option"),
                        ({"axis": "yaw", "options": {"omega0": "fast"}}, "options.omega0 'fast'")):
        with pytest.raises(ConfigError, match=named):
            parse_request(body)
