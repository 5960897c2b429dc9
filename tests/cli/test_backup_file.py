"""Backups that say which vehicle they came from (issue 10 item 6): the file format, reading it back, and the
restore plan's checks, on the in-process FakeLink. The same over real UDP: tests/integration/test_faults_restore.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink import mavparm

from selfosc_mav.backup import Backup, BackupIdentity, backup_parameters, format_backup, read_backup
from selfosc_mav.errors import ConfigError, ParameterError, ParameterTimeoutError
from selfosc_mav.link.base import VehicleIdentity
from selfosc_mav.restore import apply_restore, plan_restore
from tests.support.fake_link import FakeLink

SUB = VehicleIdentity(system_id=1, component_id=1, mav_type=12, autopilot=3)  # MAV_TYPE_SUBMARINE, ARDUPILOTMEGA
IPD = {"IPD_YAW_KI": 0.05, "IPD_YAW_KP": 0.3, "IPD_YAW_KD": 0.2, "IPD_YAW_FF": 0.0}


def _link(identity: VehicleIdentity = SUB, params: dict[str, float] | None = None) -> FakeLink:
    return FakeLink(identity=identity, params=dict(IPD) if params is None else params, int_params=())


def test_backup_records_the_vehicle_and_reads_back(tmp_path: Path) -> None:
    path = backup_parameters(_link(), list(IPD), tmp_path, "falcon", "yaw", "ipd")
    assert path.name.startswith("backup-falcon-yaw-") and path.suffix == ".parm"
    text = path.read_text()
    for line in ("# vehicle_sysid: 1", "# vehicle_compid: 1", "# vehicle_mav_type: 12", "# vehicle_autopilot: 3",
                 "# dialect: ipd", "# axis: yaw", "# profile: falcon", "# format: selfosc-mav-backup/1"):
        assert line in text.splitlines()
    backup = read_backup(path)
    assert backup.identity == BackupIdentity(system_id=1, component_id=1, mav_type=12, autopilot=3)
    assert (backup.dialect, backup.axis, backup.profile) == ("ipd", "yaw", "falcon")
    assert backup.values == pytest.approx(IPD, rel=1e-7)  # float32 storage (FakeLink stores float32)
    assert list(backup.values) == list(IPD)


def test_mavproxy_loads_a_backup_as_a_parameter_file(tmp_path: Path) -> None:
    # MAVProxy's "param load" is pymavlink's MAVParmDict.load: '#' lines are comments, NAME VALUE the rest.
    path = backup_parameters(_link(), list(IPD), tmp_path, "falcon", "yaw", "ipd")
    loaded = mavparm.MAVParmDict()
    assert loaded.load(str(path), mav=None, check=False)
    assert dict(loaded) == pytest.approx(IPD, rel=1e-7)


def test_backups_are_never_overwritten(tmp_path: Path) -> None:
    first = backup_parameters(_link(), list(IPD), tmp_path, "falcon", "yaw", "ipd")
    second = backup_parameters(_link(), list(IPD), tmp_path, "falcon", "yaw", "ipd")
    assert first != second and first.exists() and second.exists()


def test_plain_file_has_no_identity(tmp_path: Path) -> None:
    path = tmp_path / "plain.parm"
    path.write_text("# saved by hand\n# note: not a header key\nIPD_YAW_KI 0.07\nIPD_YAW_KP,0.4\n")
    backup = read_backup(path)
    assert backup.identity is None and backup.dialect is None
    assert backup.values == {"IPD_YAW_KI": 0.07, "IPD_YAW_KP": 0.4}


@pytest.mark.parametrize(("text", "named"), [
    ("# vehicle_sysid: 1\nIPD_YAW_KI 1\n", "lacks vehicle_compid, vehicle_mav_type, vehicle_autopilot"),
    ("# vehicle_sysid: one\n# vehicle_compid: 1\n# vehicle_mav_type: 12\n# vehicle_autopilot: 3\nIPD_YAW_KI 1\n",
     "bad.parm:1: header vehicle_sysid 'one' is not an integer"),
    ("# vehicle_sysid: 300\n# vehicle_compid: 1\n# vehicle_mav_type: 12\n# vehicle_autopilot: 3\nIPD_YAW_KI 1\n",
     "vehicle_sysid 300: Input should be less than or equal to 255"),
    ("# dialect: ipd\n# dialect: ardusub-4.6\nIPD_YAW_KI 1\n", "'dialect' is given twice"),
    ("# only comments\n", "has no parameters"),
    ("IPD_YAW_KI nan\n", "not a finite number"),
    ("IPD_YAW_KI 1\nIPD_YAW_KI 2\n", "IPD_YAW_KI is given twice"),
    ("ipd yaw ki 1\n", "is not a MAVLink parameter name"),
])
def test_malformed_backup_names_file_and_problem(tmp_path: Path, text: str, named: str) -> None:
    path = tmp_path / "bad.parm"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        read_backup(path)
    assert "bad.parm" in str(info.value) and named in str(info.value)


def test_binary_file_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "blob.parm"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match=r"blob\.parm"):
        read_backup(path)


def _backup(tmp_path: Path, identity: VehicleIdentity = SUB, dialect: str = "ipd",
            values: dict[str, float] | None = None) -> Backup:
    path = tmp_path / "b.parm"
    path.write_text(format_backup(values or {"IPD_YAW_KI": 0.07, "IPD_YAW_KP": 0.3},
                                  BackupIdentity.of(identity), dialect=dialect, axis="yaw", profile="falcon"))
    return read_backup(path)


def test_plan_shows_the_diff_and_writes_nothing(tmp_path: Path) -> None:
    link = _link()
    plan = plan_restore(link, _backup(tmp_path))
    assert [(r.name, r.current, r.target, r.changed) for r in plan.rows] == [
        ("IPD_YAW_KI", pytest.approx(0.05), 0.07, True), ("IPD_YAW_KP", pytest.approx(0.3), 0.3, False)]
    assert link.param_writes == []


@pytest.mark.parametrize(("other", "named"), [
    (VehicleIdentity(system_id=2, component_id=1, mav_type=12, autopilot=3), "system id"),
    (VehicleIdentity(system_id=1, component_id=1, mav_type=10, autopilot=3), "MAV_TYPE"),  # a rover
    (VehicleIdentity(system_id=1, component_id=1, mav_type=12, autopilot=12), "autopilot"),  # PX4
])
def test_foreign_backup_refused_even_with_force(tmp_path: Path, other: VehicleIdentity, named: str) -> None:
    link = _link(identity=other)
    with pytest.raises(ConfigError, match=f"another vehicle \\({named} differ"):
        plan_restore(link, _backup(tmp_path), force=True)
    assert link.param_writes == []


def test_other_component_is_the_same_vehicle(tmp_path: Path) -> None:
    link = _link(identity=VehicleIdentity(system_id=1, component_id=2, mav_type=12, autopilot=3))
    assert plan_restore(link, _backup(tmp_path)).changed == {"IPD_YAW_KI": 0.07}


def test_plain_file_needs_force(tmp_path: Path) -> None:
    path = tmp_path / "plain.parm"
    path.write_text("IPD_YAW_KI 0.07\n")
    with pytest.raises(ConfigError, match="pass --force"):
        plan_restore(_link(), read_backup(path))
    assert plan_restore(_link(), read_backup(path), force=True).changed == {"IPD_YAW_KI": 0.07}


def test_ipd_backup_on_a_vehicle_without_ipd_refused(tmp_path: Path) -> None:
    link = _link(params={"ATC_RAT_YAW_P": 0.18, "IPD_YAW_KI": 0.05})  # IPD_YAW_KI in the list, no prefix probe
    backup = _backup(tmp_path, dialect="ardusub-4.7", values={"ATC_RAT_YAW_P": 0.2})
    with pytest.raises(ConfigError, match="vehicle has no PSC_D_POS_P"):
        plan_restore(link, backup)
    stock = _link(params={"ATC_RAT_YAW_P": 0.18, "PSC_POSZ_P": 3.0})
    with pytest.raises(ConfigError, match="holds ipd parameters but the vehicle has no IPD_YAW_KI"):
        plan_restore(stock, _backup(tmp_path))
    assert link.param_writes == [] and stock.param_writes == []


def test_unknown_name_refused_before_any_write(tmp_path: Path) -> None:
    link = _link()
    backup = _backup(tmp_path, values={"IPD_YAW_KI": 0.07, "IPD_YAW_KX": 1.0, "IPD_YAW_KY": 2.0})
    with pytest.raises(ConfigError, match="no parameter IPD_YAW_KX, IPD_YAW_KY; nothing written"):
        plan_restore(link, backup)
    assert link.param_writes == []


def test_failed_write_puts_back_what_was_changed(tmp_path: Path) -> None:
    link = _link()
    link.inject_param_echo("IPD_YAW_KD", 9.0)  # the vehicle stores something else: the write cannot verify
    backup = _backup(tmp_path, values={"IPD_YAW_KI": 0.07, "IPD_YAW_KP": 0.4, "IPD_YAW_KD": 0.5, "IPD_YAW_FF": 0.1})
    plan = plan_restore(link, backup)
    with pytest.raises(ParameterError, match=r"IPD_YAW_KD not verified.*restored IPD_YAW_KI, IPD_YAW_KP"):
        apply_restore(link, plan)
    params = link.params
    assert params["IPD_YAW_KI"] == pytest.approx(0.05) and params["IPD_YAW_KP"] == pytest.approx(0.3)
    assert params["IPD_YAW_FF"] == 0.0  # never attempted
    assert not any(w.name == "IPD_YAW_FF" for w in link.param_writes)


def test_restore_writes_only_what_changed(tmp_path: Path) -> None:
    link = _link()
    plan = plan_restore(link, _backup(tmp_path))
    assert apply_restore(link, plan) == {"IPD_YAW_KI": pytest.approx(0.07)}
    assert [w.name for w in link.param_writes] == ["IPD_YAW_KI"]


def test_header_text_never_escapes_the_folder(tmp_path: Path) -> None:
    from selfosc_mav.backup import write_backup

    ident = BackupIdentity.of(SUB)
    path = write_backup({"IPD_YAW_KI": 0.05}, tmp_path, ident, dialect="ipd", axis="../../x", profile="../../etc/p")
    assert path.parent == tmp_path
    assert path.name.startswith("backup-__.._etc_p-__.._x-")  # no "/" left: a name in tmp_path


def test_failed_read_back_puts_back_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # every write verified by its echo, then the read-back never gets an answer (one lost answer is asked again:
    # see test_writeback): all or nothing, so the old values return
    link = _link()
    plan = plan_restore(link, _backup(tmp_path))

    def read_unanswered(name: str, timeout_s: float = 3.0) -> float:
        raise ParameterTimeoutError(f"reading {name}: no PARAM_VALUE within {timeout_s:g} s")

    monkeypatch.setattr(link, "read_param", read_unanswered)
    with pytest.raises(ParameterError, match=r"read-back after writing failed.*previous values were put back"):
        apply_restore(link, plan, read_deadline_s=0.5)
    assert link.params["IPD_YAW_KI"] == pytest.approx(0.05)
    assert [(w.name, round(w.sent, 6)) for w in link.param_writes] == [("IPD_YAW_KI", 0.07), ("IPD_YAW_KI", 0.05)]
