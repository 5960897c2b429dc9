"""History from the out folder: command-line runs beside the service's, and runs of an earlier service process."""

from __future__ import annotations

from selfosc_mav.config import load_profile
from selfosc_mav.tune import TuneOptions, tune
from tests.service.conftest import Service, ServiceFactory, falcon_link
from tests.service.sse import read_events


def test_a_command_line_run_in_the_out_folder_is_in_the_history(service: Service) -> None:
    outcome = tune(falcon_link(), load_profile("falcon"), TuneOptions(axis="yaw", out_dir=service.out, dry_run=True))
    run_id = outcome.report_path.name.removesuffix(".report.json")
    (service.out / f"{run_id}0-exp1.record.json").write_text("{}", encoding="utf-8")  # not of this run
    rows = service.client.get("/api/runs").json()
    assert [r["id"] for r in rows] == [run_id]
    assert rows[0]["axis"] == "yaw" and rows[0]["state"] == "done" and rows[0]["exit"] == "nothing changed (dry run)"
    detail = service.client.get(f"/api/runs/{run_id}").json()
    assert detail["report"]["model"] == "linear"
    names = {f["name"] for f in detail["files"]}
    assert names == {outcome.report_path.name, f"{run_id}.png", f"{run_id}.tuned.parm",
                     f"{run_id}-exp1.record.json", f"{run_id}-exp2.record.json"}
    events = read_events(service.client, f"/api/runs/{run_id}/events")
    assert [k for k, _ in events] == ["state", "result"]
    assert events[-1][1]["report"]["model"] == "linear"


def test_runs_of_an_earlier_service_process_stay_in_the_history(service_factory: ServiceFactory) -> None:
    first = service_factory()
    run_id = first.post("/api/runs", {"axis": "depth", "options": {"dry_run": True}}).json()["id"]
    first.wait_state(run_id, {"done", "failed", "stopped"})
    first.client.__exit__(None, None, None)
    second = service_factory()
    rows = second.client.get("/api/runs").json()
    assert [r["id"] for r in rows] == [run_id]
    assert rows[0]["axis"] == "depth" and rows[0]["state"] == "done"
    detail = second.client.get(f"/api/runs/{run_id}").json()
    assert detail["report"]["axis"] == "heave"
    assert {f["kind"] for f in detail["files"]} >= {"report", "record", "tuned"}
