"""The service's JSON API against the FakeLink: runs, events, stop, history, files, refusals."""

from __future__ import annotations

import json
import time

from selfosc_mav.errors import LinkTimeoutError
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.service.app import TOKEN_HEADER
from tests.service.conftest import HEADERS, TOKEN, GatedLink, PausingLink, Service, ServiceFactory, falcon_link
from tests.service.sse import read_events

TERMINAL = {"done", "failed", "stopped"}
IPD_YAW = ["IPD_YAW_KI", "IPD_YAW_KP", "IPD_YAW_KD", "IPD_YAW_KNL", "IPD_YAW_RLIM", "IPD_YAW_FF"]


def _run_folders(service: Service) -> list[str]:
    return sorted(p.name for p in service.out.iterdir()) if service.out.exists() else []


def test_page_carries_the_token_and_static_files_are_served(service: Service) -> None:
    page = service.client.get("/")
    assert page.status_code == 200
    assert f'<meta name="selfosc-token" content="{TOKEN}">' in page.text
    assert "{{CSRF_TOKEN}}" not in page.text
    assert service.client.get("/static/app.js").text == "// page script\n"
    assert service.client.get("/static/missing.js").status_code == 404


def test_status_of_a_connected_idle_vehicle(service: Service) -> None:
    status = service.client.get("/api/status").json()
    assert status["link"] == {"url": "fake:", "connected": True, "last_heartbeat_age_s": 0.0, "reconnects": 0,
                              "error": None}
    assert status["vehicle"]["armed"] is True
    assert status["vehicle"]["mode"] == 19  # MANUAL (FakeLink's start)
    assert status["run"] is None


def test_status_reads_the_dialect_and_gains(service_factory: ServiceFactory) -> None:
    service = service_factory(read_gains=True)
    deadline = time.monotonic() + 30.0
    while (vehicle := service.client.get("/api/status").json()["vehicle"])["dialect"] is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert vehicle["dialect"] == "ipd"  # the FakeLink has IPD_* parameters (tests/support/fake_link.py)
    assert vehicle["gains"]["IPD_YAW_KI"] == service.link.read_param("IPD_YAW_KI")
    assert set(vehicle["gains"]) >= {"IPD_YAW_KP", "IPD_Z_KD"}


def test_a_dry_run_goes_to_done_with_its_report_files_and_events(service: Service) -> None:
    started = service.post("/api/runs", {"axis": "yaw", "options": {"dry_run": True}})
    assert started.status_code == 202, started.text
    run_id = started.json()["id"]
    assert run_id.startswith("yaw-")
    events = read_events(service.client, f"/api/runs/{run_id}/events")
    kinds = [k for k, _ in events]
    states = [d["state"] for k, d in events if k == "state"]
    assert states == ["starting", "running", "done"]  # a dry run writes no parameters: no "writing"
    assert kinds[-1] == "result"
    result = events[-1][1]
    assert result["state"] == "done" and result["error"] is None
    report = result["report"]
    # paper §4.1: the two FALCON yaw experiments choose the linear model (as tests/unit/test_tune_pipeline.py)
    assert report["model"] == "linear" and report["written"] is False
    assert "dry run: nothing written" in result["notes"]
    samples = [d for k, d in events if k == "sample"]
    assert samples and {s["experiment"] for s in samples} == {1, 2}
    assert all(set(s) == {"t", "x", "u", "experiment"} for s in samples)
    progress = [d for k, d in events if k == "progress"]
    assert {p["phase"] for p in progress} == {"settle", "relay"}
    assert max(p["cycles"] for p in progress) >= 3  # the discarded cycle and two analysed (evidence_min_cycles)
    assert any(p["x_m"] is not None and p["period_s"] is not None for p in progress)
    assert any(k == "log" and d["message"].startswith("experiment 2:") for k, d in events)

    detail = service.client.get(f"/api/runs/{run_id}").json()
    assert detail["state"] == "done" and detail["exit"] == "nothing changed (dry run)"
    assert detail["verdict"] == "unchanged" and detail["exit_code"] == 4  # as tune-yaw --dry-run exits (README)
    assert detail["report"]["model"] == "linear"
    kinds_of = {f["kind"] for f in detail["files"]}
    assert kinds_of >= {"report", "plot", "tuned", "record"}
    report_file = next(f for f in detail["files"] if f["kind"] == "report")
    download = service.client.get(report_file["url"])
    assert download.status_code == 200
    assert json.loads(download.text)["model"] == "linear"
    listing = service.client.get("/api/runs").json()
    assert [r["id"] for r in listing] == [run_id]
    assert listing[0]["state"] == "done" and listing[0]["summary"].startswith("linear model, design stable")


def test_a_late_subscriber_gets_the_replay(service: Service) -> None:
    run_id = service.post("/api/runs", {"axis": "yaw", "options": {"dry_run": True}}).json()["id"]
    service.wait_state(run_id, TERMINAL)
    events = read_events(service.client, f"/api/runs/{run_id}/events")
    assert events[0] == ("state", {"state": "starting"})
    assert events[-1][0] == "result"
    # a reconnecting EventSource resumes after the last event it saw
    again = read_events(service.client, f"/api/runs/{run_id}/events", headers={"Last-Event-ID": "3"})
    assert len(again) == len(events) - 3


def test_a_second_start_is_refused_and_stop_takes_the_ctrl_c_path(service: Service) -> None:
    link = service.link
    link.gate.clear()  # the run waits at its first sample
    run_id = service.post("/api/runs", {"axis": "yaw", "options": {"dry_run": True}}).json()["id"]
    assert link.samples_seen.wait(10.0)
    second = service.post("/api/runs", {"axis": "depth"})
    assert second.status_code == 409
    assert run_id in second.json()["error"]
    assert service.client.get("/api/status").json()["run"]["id"] == run_id
    link.gate.set()
    time.sleep(0.3)  # let it send overrides
    assert service.post("/api/runs/current/stop").json() == {"stopped": True}
    run = service.wait_state(run_id, TERMINAL, timeout_s=20.0)
    assert run["state"] == "stopped", run
    assert link.held_overrides == {}  # the override was released
    assert link.was_released([4])
    assert any(n.startswith("stopped by the web page: RC override released") for n in run["notes"]), run["notes"]
    # the record of the experiment the Stop ended says how (abort reason of the Ctrl-C path); an earlier
    # experiment may have finished within the 0.3 s above
    texts = [service.client.get(f["url"]).text for f in run["files"] if f["kind"] in ("record", "journal")]
    assert any("interrupted" in text for text in texts), texts
    assert service.post("/api/runs/current/stop").json() == {"stopped": False}


def test_stop_with_no_run(service: Service) -> None:
    response = service.post("/api/runs/current/stop")
    assert response.status_code == 200
    assert response.json() == {"stopped": False}


def test_bad_axis_and_options_are_refused_with_the_value_named(service: Service) -> None:
    cases = [
        ({"axis": "roll"}, "roll"),
        ({"axis": "yaw", "options": {"omega0": -1}}, "options.omega0"),
        ({"axis": "yaw", "options": {"gain": 3}}, "options.gain: unknown option"),
        ({"axis": "yaw", "options": {"dialect": "px4"}}, "options.dialect"),
        ({"axis": "yaw", "options": {"nise_threshold": 11}}, "options.nise_threshold"),
        ({"axis": "yaw", "options": {"verify": True, "verify_step": 500}}, "--verify-step 500"),
        ({"axis": "yaw", "speed": 1}, "speed: unknown option"),
    ]
    for body, named in cases:
        response = service.post("/api/runs", body)
        assert response.status_code == 422, (body, response.text)
        assert named in response.json()["error"], (body, response.json())
    bad_json = service.client.post("/api/runs", content=b"{", headers={**HEADERS, "Content-Type": "application/json"})
    assert bad_json.status_code == 400
    assert _run_folders(service) == []  # nothing started, nothing written
    assert service.link.param_writes == [] and service.link.overrides == []


def test_posts_need_the_token_and_the_same_origin(service: Service) -> None:
    body = {"axis": "yaw", "options": {"dry_run": True}}
    refusals = [
        {},
        {TOKEN_HEADER: "wrong"},
        {**HEADERS, "Origin": "http://evil.example"},
        {**HEADERS, "Origin": "null"},
        {**HEADERS, "Sec-Fetch-Site": "cross-site"},
    ]
    for headers in refusals:
        for path, payload in (("/api/runs", body), ("/api/runs/current/stop", None),
                              ("/api/restore", {"backup": "x.parm", "confirm": True})):
            response = service.post(path, payload, headers=headers)
            assert response.status_code == 403, (path, headers, response.text)
            assert "error" in response.json()
    assert _run_folders(service) == []
    same_origin = service.post("/api/runs", body, headers={**HEADERS, "Origin": "http://testserver",
                                                           "Sec-Fetch-Site": "same-origin"})
    assert same_origin.status_code == 202, same_origin.text
    service.wait_state(same_origin.json()["id"], TERMINAL)
    # behind a reverse proxy the page's origin is the host the proxy forwards
    proxied = service.post("/api/runs", body, headers={**HEADERS, "Origin": "http://blueos.local",
                                                       "X-Forwarded-Host": "blueos.local"})
    assert proxied.status_code == 202, proxied.text
    service.wait_state(proxied.json()["id"], TERMINAL)
    spoofed = service.post("/api/runs", body, headers={**HEADERS, "Origin": "http://evil.example",
                                                       "X-Forwarded-Host": "blueos.local"})
    assert spoofed.status_code == 403


def test_no_vehicle_is_503(service_factory: ServiceFactory) -> None:
    def no_vehicle() -> VehicleLink:
        raise LinkTimeoutError("no HEARTBEAT within 0.1 s")

    service = service_factory(factory=no_vehicle)
    response = service.post("/api/runs", {"axis": "yaw"})
    assert response.status_code == 503
    assert "no HEARTBEAT" in response.json()["error"] or "not connected" in response.json()["error"]
    status = service.client.get("/api/status").json()
    assert status["link"]["connected"] is False
    assert status["vehicle"]["armed"] is None


def test_the_link_is_reconnected_after_a_loss(service_factory: ServiceFactory) -> None:
    links: list[GatedLink] = []

    def factory() -> VehicleLink:
        links.append(falcon_link())
        return links[-1]

    service = service_factory(factory=factory)
    service.wait_connected()
    links[0].inject_link_drop()
    deadline = time.monotonic() + 30.0
    while (link := service.client.get("/api/status").json()["link"])["reconnects"] < 1:
        assert time.monotonic() < deadline, link
        time.sleep(0.05)
    assert service.wait_connected()["link"]["reconnects"] == 1
    assert len(links) == 2


def test_files_only_of_the_run(service: Service) -> None:
    run_id = service.post("/api/runs", {"axis": "yaw", "options": {"dry_run": True}}).json()["id"]
    service.wait_state(run_id, TERMINAL)
    (service.out / "secret.txt").write_text("no", encoding="utf-8")
    for name in ("run.json", "..%2Fsecret.txt", "%2E%2E%2Fsecret.txt", "secret.txt"):
        response = service.client.get(f"/api/runs/{run_id}/files/{name}")
        assert response.status_code == 404, name
    assert service.client.get("/api/runs/nope/files/x.png").status_code == 404
    assert service.client.get("/api/runs/nope").status_code == 404
    assert service.client.get("/api/runs/nope/events").status_code == 404


def test_stop_in_the_verification_step_puts_the_backup_back(service_factory: ServiceFactory) -> None:
    links: list[GatedLink] = []

    def factory() -> VehicleLink:
        links.append(falcon_link(PausingLink))
        return links[-1]

    service = service_factory(factory=factory)
    service.wait_connected()
    link = links[0]
    assert isinstance(link, PausingLink)
    before = {n: link.read_param(n) for n in IPD_YAW}
    options = {"verify": True, "revert_on_fail": True}
    run_id = service.post("/api/runs", {"axis": "yaw", "options": options}).json()["id"]
    assert link.paused.wait(60.0)
    assert service.wait_state(run_id, {"verifying"}, timeout_s=10.0)["state"] == "verifying"
    assert any(w.name == "IPD_YAW_KI" for w in link.param_writes)  # the new gains are on the vehicle
    assert service.post("/api/runs/current/stop").json() == {"stopped": True}
    link.gate.set()
    run = service.wait_state(run_id, TERMINAL, timeout_s=30.0)
    assert run["state"] == "stopped", run
    assert "verification step interrupted" in run["notes"]
    # the Ctrl-C path with --revert-on-fail: the values found before the first write are back
    assert {n: link.read_param(n) for n in IPD_YAW} == before
    assert run["report"] is not None and run["report"]["written"] is False
    states = [d["state"] for k, d in read_events(service.client, f"/api/runs/{run_id}/events") if k == "state"]
    assert states == ["starting", "running", "writing", "verifying", "stopped"]


def test_a_reader_leaving_mid_run_does_not_touch_the_run(service: Service) -> None:
    run_id = service.post("/api/runs", {"axis": "yaw", "options": {"dry_run": True}}).json()["id"]
    first = read_events(service.client, f"/api/runs/{run_id}/events", until="sample", limit=5)
    assert first  # the browser closes here, mid-run
    run = service.wait_state(run_id, TERMINAL)
    assert run["state"] == "done" and run["report"]["model"] == "linear"


def test_a_loopback_service_answers_only_to_loopback_names(service_factory: ServiceFactory) -> None:
    service = service_factory(allowed_hosts=frozenset({"127.0.0.1", "localhost", "::1"}))
    for host in ("127.0.0.1:8088", "localhost:8088", "[::1]:8088", "localhost"):
        assert service.client.get("/", headers={"Host": host}).status_code == 200, host
    # DNS rebinding: another site's name pointed at 127.0.0.1 must not get the page (and its token)
    for host in ("evil.example:8088", "evil.example", "127.0.0.1.evil.example:8088"):
        response = service.client.get("/", headers={"Host": host})
        assert response.status_code == 403, host
        assert TOKEN not in response.text and "evil.example" in response.json()["error"]


def test_errors_are_json_everywhere(service: Service) -> None:
    for method, path, status in (("GET", "/api/nothing", 404), ("DELETE", "/api/runs", 405),
                                 ("GET", "/api/runs/current/stop", 405)):
        response = service.client.request(method, path)
        assert response.status_code == status, (method, path)
        assert isinstance(response.json()["error"], str)
