"""Run records survive SIGKILL (issue 10 item 5) and bad records are refused by name (item 7, the record part)."""

from __future__ import annotations

import json
import logging
import math
import shutil
from pathlib import Path

import pytest

from selfosc_mav import cli
from selfosc_mav.axes import Axis
from selfosc_mav.errors import ConfigError, ExperimentAbort
from selfosc_mav.experiment import record as record_mod
from selfosc_mav.experiment.plan import ExperimentPlan, Progress
from selfosc_mav.experiment.record import JOURNAL_FORMAT, RecordJournal, RunRecord, journal_path
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.relay import RelaySettings
from tests.support.fake_link import FakeLink, FakePlant

# FALCON yaw, paper Table 1 (I_r 80, k_r 300), through a 600 N·m full-scale yaw command.
FALCON_YAW = {"alpha": 80.0, "k_lin": 300.0, "full_scale": 600.0}
RATE_HZ = 200.0


def falcon_link() -> FakeLink:
    return FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True)  # type: ignore[arg-type]


def yaw_plan(**overrides: object) -> ExperimentPlan:
    base: dict[str, object] = {
        "axis": "yaw", "channel": 4,
        # Paper Table 2 experiment 1: x_a = 10°, C = 300 N·m = 0.5 of 600 N·m.
        "relay": RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5),
        "settle_s": 0.5, "max_duration_s": 30.0, "telemetry_rate_hz": RATE_HZ, "evidence_min_cycles": None,
    }
    base.update(overrides)
    return ExperimentPlan(**base)  # type: ignore[arg-type]


class Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs in the experiment (the test copies the files first)."""


def killed_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, at_relay_s: float) -> tuple[Path, int]:
    """Run until ``at_relay_s`` of relay time, snapshot the journal as SIGKILL would leave it; returns the
    snapshot and the number of samples the experiment had taken by then."""
    monkeypatch.setattr(record_mod, "JOURNAL_FLUSH_S", 0.0)  # the FakeLink runs far faster than wall time
    path = tmp_path / "yaw-x-exp1.record.json"
    snapshot = tmp_path / "killed.record.jsonl"
    taken = 0

    def progress(p: Progress) -> None:
        nonlocal taken
        taken += 1
        if p.phase == "relay" and p.elapsed_s >= at_relay_s:
            shutil.copyfile(journal_path(path), snapshot)
            raise Killed

    with pytest.raises(Killed):
        RelayExperiment(falcon_link(), yaw_plan(), path, progress).run()
    return snapshot, taken


def test_journal_of_a_killed_run_holds_every_sample_so_far(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    snapshot, taken = killed_run(tmp_path, monkeypatch, at_relay_s=8.0)
    header = json.loads(snapshot.read_text().splitlines()[0])["journal"]
    assert header["format"] == JOURNAL_FORMAT and header["record"]["axis"] == "yaw"
    record = RunRecord.load(snapshot)
    assert record.outcome == "running"
    assert len(record.time_s) == taken  # a sample is journaled before its progress report
    # settle 0.5 s at 200 Hz, both ends (+1 when the 0.005 s steps add up to just under 0.5)
    assert record.relay_start_index in (101, 102)
    assert record.echo_channel == 4 and record.pilot_watch is True
    assert len(record.echo_time_s) == record.relay_samples
    assert record.relay_duration_s() == pytest.approx(8.0, abs=1.0 / RATE_HZ)
    # `analyze` redoes identification from it: 8 s of FALCON yaw are ~4.7 periods (ω = 3.7 rad/s, Table 2)
    code = cli.main(["--profile", "falcon", "analyze", str(snapshot)])
    assert code in (0, 1)  # a design came out (0 stable, 1 rejected by the stability check)


def test_analyze_names_a_journal_with_too_few_cycles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    snapshot, _ = killed_run(tmp_path, monkeypatch, at_relay_s=0.6)
    code = cli.main(["--profile", "falcon", "analyze", str(snapshot)])
    err = capsys.readouterr().err
    assert code == 1 and f"record {snapshot}" in err and "did not finish" in err


def test_truncated_last_line_is_ignored_with_a_warning(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       caplog: pytest.LogCaptureFixture) -> None:
    snapshot, _ = killed_run(tmp_path, monkeypatch, at_relay_s=2.0)
    whole = RunRecord.load(snapshot)
    text = snapshot.read_text()
    snapshot.write_text(text[:-7])  # killed in the middle of writing the last sample line
    with caplog.at_level(logging.WARNING):
        cut = RunRecord.load(snapshot)
    assert len(cut.time_s) == len(whole.time_s) - 1
    assert f"line {len(text.splitlines())} was cut short" in caplog.text


def test_normal_end_replaces_the_journal_by_the_final_record(tmp_path: Path) -> None:
    path = tmp_path / "yaw.record.json"
    result = RelayExperiment(falcon_link(), yaw_plan(), path).run()
    assert path.exists() and not journal_path(path).exists()
    saved = RunRecord.load(path)
    assert saved.time_s == result.record.time_s and saved.outcome == "complete"


def test_abort_keeps_the_final_record_and_its_release_outcome(tmp_path: Path) -> None:
    # a dropped link cannot confirm the release (FakeLink.release_override returns False, as MavlinkLink does
    # when no RC_CHANNELS report shows neutral in time)
    link = falcon_link()
    link.inject_link_drop(at_time_s=5.0)
    path = tmp_path / "yaw.record.json"
    with pytest.raises(ExperimentAbort) as info:
        RelayExperiment(link, yaw_plan(), path).run()
    assert info.value.reason == "link_lost"
    assert "override release NOT confirmed" in str(info.value)
    record = RunRecord.load(path)
    assert record.release_confirmed is False and "override release NOT confirmed" in record.message
    assert any("NOT confirmed" in n for n in record.notes)


def test_unconfirmed_release_after_a_complete_run_is_in_record_and_result() -> None:
    link = FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ, armed=True)
    link.inject_release_unconfirmed()  # the release goes out, the vehicle never reports neutral again
    result = RelayExperiment(link, yaw_plan()).run()
    assert result.release_confirmed is False
    assert "override release NOT confirmed: the vehicle did not report RC4 back at neutral" in result.record.message


def test_journal_flushes_in_batches_by_wall_time(tmp_path: Path) -> None:
    now = [0.0]
    record = RunRecord(axis="yaw", vehicle_system_id=1, hysteresis=0.1, relay_amplitude=0.5, setpoint=math.nan,
                       started_utc="2026-01-01T00:00:00+00:00")
    path = tmp_path / "j.record.jsonl"
    journal = RecordJournal(path, record, clock=lambda: now[0])
    assert len(path.read_text().splitlines()) == 1  # the header at once
    for k in range(10):
        now[0] = 0.01 * k
        journal.sample(0.005 * k, 0.0, 0.0, 0.0, 0.0)
    assert len(path.read_text().splitlines()) == 1  # 0.09 s of wall time: still batched
    now[0] = record_mod.JOURNAL_FLUSH_S
    journal.sample(0.05, 0.0, 0.0, 0.0, 0.0)
    assert len(path.read_text().splitlines()) == 12  # flushed: at most JOURNAL_FLUSH_S lost to a SIGKILL
    journal.close()
    loaded = RunRecord.load(path)
    assert len(loaded.time_s) == 11 and math.isnan(loaded.setpoint)


def write_journal(path: Path, lines: list[str]) -> Path:
    header = {"journal": {"format": JOURNAL_FORMAT, "record": {
        "axis": "yaw", "vehicle_system_id": 1, "hysteresis": 0.1, "relay_amplitude": 0.5, "setpoint": 0.0,
        "started_utc": "2026-01-01T00:00:00+00:00"}}}
    path.write_text("\n".join([json.dumps(header), *lines]) + "\n")
    return path


@pytest.mark.parametrize(("lines", "message"), [
    (['{"s":[0.0,0,0,0,0]}', "not json", '{"s":[0.01,0,0,0,0]}'], r"line 3 is not JSON"),
    (['{"s":[0.0,0,0,0]}'], r"line 2: a sample has 5 numbers"),
    (['{"x":1}'], r"line 2: unknown journal entry 'x'"),
    (['{"s":[0.0,0,0,0,0]}', '{"s":[0.01,NaN,0,0,0]}'], r"value\[1\] is nan, not a finite number"),
    (['{"s":[0.0,0,0,0,0]}', '{"s":[0.01,0,0,0,0]}', '{"s":[0.005,0,0,0,0]}'],
     r"time_s\[2\] = 0.005 s does not come after time_s\[1\] = 0.01 s"),
    (['{"set":{"hysteresis":-1}}'], r"hysteresis: Input should be greater than 0"),
])
def test_malformed_journal_is_refused_naming_file_and_line(tmp_path: Path, lines: list[str], message: str) -> None:
    path = write_journal(tmp_path / "bad.record.jsonl", lines)
    with pytest.raises(ConfigError, match=message) as info:
        RunRecord.load(path)
    assert str(path) in str(info.value)


def test_final_record_with_nan_or_backward_time_is_refused_naming_the_index(tmp_path: Path) -> None:
    base = {"axis": "yaw", "vehicle_system_id": 1, "hysteresis": 0.1, "relay_amplitude": 0.5, "setpoint": 0.0,
            "started_utc": "x", "time_s": [0.0, 0.01, 0.02], "value": [0.0, 0.1, 0.2], "rate": [0.0] * 3,
            "error": [0.0] * 3, "command": [0.0] * 3}
    nan = tmp_path / "nan.record.json"
    nan.write_text(json.dumps({**base, "command": [0.0, float("nan"), 0.0]}))  # Python writes NaN
    with pytest.raises(ConfigError, match=rf"run record {nan}: command\[1\] is nan"):
        RunRecord.load(nan)
    back = tmp_path / "back.record.json"
    back.write_text(json.dumps({**base, "time_s": [0.0, 0.02, 0.01]}))
    with pytest.raises(ConfigError, match=rf"run record {back}: time_s\[2\] = 0.01 s does not come after"):
        RunRecord.load(back)
    # and `analyze` says so with exit 2, naming the file
    assert cli.main(["--profile", "falcon", "analyze", str(back)]) == 2


def test_analyze_exit_2_names_an_unreadable_journal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_journal(tmp_path / "bad.record.jsonl", ['{"s":[0.0,0,0,0,0]}', "garbage", '{"s":[1,0,0,0,0]}'])
    assert cli.main(["--profile", "falcon", "analyze", str(path)]) == 2
    assert f"run record {path}: line 3 is not JSON" in capsys.readouterr().err


def test_record_of_an_abort_before_the_setpoint_loads(tmp_path: Path) -> None:
    # disarmed, not allowed to arm: stopped in the precheck, setpoint never chosen (NaN, saved as null)
    link = FakeLink(yaw=FakePlant(**FALCON_YAW), sample_rate_hz=RATE_HZ)  # type: ignore[arg-type]
    path = tmp_path / "d.record.json"
    with pytest.raises(ExperimentAbort, match="disarmed"):
        RelayExperiment(link, yaw_plan(), path).run()
    record = RunRecord.load(path)
    assert record.abort_reason == "disarmed" and math.isnan(record.setpoint) and not record.time_s


@pytest.mark.parametrize("axis", ["yaw", "heave"])
def test_record_axis_is_the_axis_enum_and_stays_a_string_in_json(tmp_path: Path, axis: str) -> None:
    # a record written before the Axis enum (plain "yaw"/"heave") loads, and saves the same string back
    old = {"axis": axis, "vehicle_system_id": 1, "hysteresis": 0.1, "relay_amplitude": 0.5, "setpoint": 0.0,
           "started_utc": "x", "time_s": [0.0, 0.01], "value": [0.0, 0.1], "rate": [0.0] * 2,
           "error": [0.0] * 2, "command": [0.0] * 2}
    path = tmp_path / "old.record.json"
    path.write_text(json.dumps(old))
    record = RunRecord.load(path)
    assert record.axis is Axis(axis)
    record.save(path)
    assert json.loads(path.read_text())["axis"] == axis
    journal = write_journal(tmp_path / "j.record.jsonl", ['{"s":[0.0,0,0,0,0]}', f'{{"set":{{"axis":"{axis}"}}}}'])
    assert RunRecord.load(journal).axis is Axis(axis)
