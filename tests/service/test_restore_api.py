"""Backups listed and restored through the API: refusals write nothing; a restore writes, reads back, and keeps
the values it replaced."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from selfosc_mav.backup import BackupIdentity, read_backup, write_backup
from tests.service.conftest import Service


def _backup(service: Service, values: dict[str, float], folder: Path | None = None,
            identity: BackupIdentity | None = None, dialect: str = "ipd") -> str:
    out = folder or service.out
    path = write_backup(values, out, identity or BackupIdentity.of(service.link.identity), dialect=dialect,
                        axis="yaw", profile="falcon", made_for="test")
    return path.relative_to(service.out).as_posix()


def test_backups_are_listed_newest_first_with_their_counts(service: Service) -> None:
    first = _backup(service, {"IPD_YAW_KI": 0.1, "IPD_YAW_KP": 0.2})
    time.sleep(1.1)  # the file names carry the second
    second = _backup(service, {"IPD_YAW_KI": 0.3}, folder=service.out / "yaw-20261216T000000Z")
    (service.out / "notes.parm").write_text("this is not a parameter file\n", encoding="utf-8")
    (service.out / "yaw-x.tuned.parm").write_text("IPD_YAW_KI 1\n", encoding="utf-8")
    rows = service.client.get("/api/backups").json()
    assert [r["name"] for r in rows] == [second, first]
    assert rows[1]["params"] == 2 and rows[1]["axis"] == "yaw"
    assert rows[1]["created_utc"].endswith("Z")


def test_a_restore_writes_reads_back_and_keeps_what_it_replaced(service: Service) -> None:
    link = service.link
    before = link.read_param("IPD_YAW_KP")
    ki_before = link.read_param("IPD_YAW_KI")
    name = _backup(service, {"IPD_YAW_KI": 0.125, "IPD_YAW_KP": before})
    response = service.post("/api/restore", {"backup": name, "confirm": True})
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["written"] == {"IPD_YAW_KI": 0.125}  # the unchanged one is not written again
    assert result["readback"]["IPD_YAW_KI"] == pytest.approx(0.125)
    assert link.read_param("IPD_YAW_KI") == pytest.approx(0.125)
    kept = result["pre_restore_backup"]
    assert kept in {r["name"] for r in service.client.get("/api/backups").json()}
    assert read_backup(service.out / kept).values["IPD_YAW_KI"] == pytest.approx(ki_before)


@pytest.mark.parametrize("body, status, named", [
    ({"confirm": True}, 400, "backup"),
    ({"backup": "B", "confirm": False}, 400, "confirm"),
    ({"backup": "B"}, 400, "confirm"),
    ({"backup": "B", "confirm": True, "force": True}, 400, "force"),
    ({"backup": "nope.parm", "confirm": True}, 404, "nope.parm"),
    ({"backup": "../outside.parm", "confirm": True}, 404, "outside.parm"),
])
def test_refused_requests_write_nothing(service: Service, body: dict[str, object], status: int,
                                        named: str) -> None:
    name = _backup(service, {"IPD_YAW_KI": 0.125})
    (service.out.parent / "outside.parm").write_text("IPD_YAW_KI 9\n", encoding="utf-8")
    body = {k: (name if v == "B" else v) for k, v in body.items()}
    response = service.post("/api/restore", body)
    assert response.status_code == status, response.text
    assert named in response.json()["error"]
    assert service.link.param_writes == []


def test_a_malformed_a_foreign_and_another_vehicles_file_are_refused(service: Service) -> None:
    service.out.mkdir(parents=True, exist_ok=True)
    (service.out / "broken.parm").write_text("# format: selfosc-mav-backup/1\nIPD_YAW_KI nan-ish\n", encoding="utf-8")
    (service.out / "plain.parm").write_text("IPD_YAW_KI 0.125\n", encoding="utf-8")  # MAVProxy's, no identity
    other = _backup(service, {"IPD_YAW_KI": 0.125},
                    identity=BackupIdentity(system_id=7, component_id=1, mav_type=12, autopilot=3))
    missing = _backup(service, {"IPD_YAW_KI": 0.125, "NO_SUCH_PARAM": 1.0})
    ardusub = _backup(service, {"ATC_RAT_YAW_P": 0.2}, dialect="ardusub-4.7")
    cases = [("broken.parm", 400, "malformed"), ("plain.parm", 422, "which vehicle"),
             (other, 422, "another vehicle"), (missing, 422, "NO_SUCH_PARAM"), (ardusub, 422, "ardusub-4.7")]
    for name, status, named in cases:
        response = service.post("/api/restore", {"backup": name, "confirm": True})
        assert response.status_code == status, (name, response.text)
        assert named in response.json()["error"], (name, response.json())
    assert service.link.param_writes == []
    assert not list(service.out.glob("pre-restore-*"))


def test_no_restore_while_a_run_is_going(service: Service) -> None:
    name = _backup(service, {"IPD_YAW_KI": 0.125})
    service.link.gate.clear()
    run_id = service.post("/api/runs", {"axis": "yaw", "options": {"dry_run": True}}).json()["id"]
    assert service.link.samples_seen.wait(10.0)
    response = service.post("/api/restore", {"backup": name, "confirm": True})
    assert response.status_code == 409
    assert run_id in response.json()["error"]
    assert service.link.param_writes == []
    service.link.gate.set()
    service.wait_state(run_id, {"done", "failed", "stopped"})
