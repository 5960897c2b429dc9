"""The vehicle commands' command line: bad input named, offline analysis of saved records."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from selfosc_mav.cli import main
from selfosc_mav.config import load_profile
from selfosc_mav.tune import TuneOptions, tune
from tests.support.fake_link import FakeLink, FakePlant


@pytest.fixture(scope="module")
def falcon_records(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], dict[str, object]]:
    """Two FALCON yaw records (paper Table 1 plant on the FakeLink) and the live run's report."""
    out = tmp_path_factory.mktemp("falcon")
    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0), sample_rate_hz=200.0,
                    armed=True)
    outcome = tune(link, load_profile("falcon"), TuneOptions(axis="yaw", out_dir=out, dry_run=True))
    return outcome.records, outcome.report.model_dump()


def test_analyze_reproduces_the_live_run(falcon_records: tuple[list[Path], dict[str, object]], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    records, live = falcon_records
    out = tmp_path / "offline.json"
    code = main(["--profile", "falcon", "analyze", *map(str, records), "--json", str(out)])
    assert code == 0
    offline = json.loads(out.read_text())
    assert offline["identified"] == live["identified"]
    assert offline["design"]["KI"] == pytest.approx(live["design"]["KI"])  # type: ignore[index]
    assert offline["model"] == "linear"
    text = capsys.readouterr().out
    assert "condition (23)" in text and "offline analysis: nothing written" in text


def test_analyze_with_other_model_function(falcon_records: tuple[list[Path], dict[str, object]],
                                           tmp_path: Path) -> None:
    records, _ = falcon_records
    out = tmp_path / "b.json"
    assert main(["--profile", "falcon", "analyze", *map(str, records), "--model-function", "butterworth",
                 "--omega0", "2.0", "--json", str(out)]) == 0
    design = json.loads(out.read_text())["design"]
    # Butterworth 3rd order at ω0 = 2: a1 = 2/ω0, a2 = 2/ω0², a3 = 1/ω0³ (s³ + 2s² + 2s + 1 normalized).
    assert (design["a1"], design["a2"], design["a3"]) == pytest.approx((1.0, 0.5, 0.125))


def test_analyze_rejects_a_non_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.json"
    bad.write_text('{"axis": "roll"}')
    assert main(["analyze", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "notes.json" in err and "axis" in err


def test_tune_without_connection_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--profile", "falcon", "tune-yaw"]) == 2
    assert "pass --connect URL" in capsys.readouterr().err


def test_unknown_profile_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--connect", "udpout:127.0.0.1:9", "--profile", "nosuch", "tune-depth"]) == 2
    assert "unknown vehicle profile 'nosuch'" in capsys.readouterr().err


def test_silent_vehicle_times_out_with_the_address(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code = main(["--connect", "udpin:127.0.0.1:0", "--connect-timeout", "0.5", "--profile", "falcon",
                 "tune-yaw", "--out", str(tmp_path)])
    assert code == 1
    err = capsys.readouterr().err
    assert "udpin:127.0.0.1:0" in err and "heartbeat" in err.lower()
    assert not any(tmp_path.iterdir())


def test_restore_rejects_a_bad_backup(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "backup.parm"
    bad.write_text("IPD_YAW_KI not-a-number\n")
    assert main(["--connect", "udpout:127.0.0.1:9", "restore", str(bad)]) == 2
    assert "backup.parm:1: value 'not-a-number' of IPD_YAW_KI" in capsys.readouterr().err

