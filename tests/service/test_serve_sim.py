"""``selfosc-mav serve`` as a process against the bundled simulator: a dry run started over HTTP, followed by its
server-sent events to the result; the service survives the vehicle going away and coming back."""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from sim.pytest_plugin import SimFactory
from tests.service.sse import read_events

TOKEN = "integration-token"
HEADERS = {"X-Selfosc-Token": TOKEN}


class Served(str):
    """The service's base URL (a str, as ``serve`` yielded first), with ``url`` and its process ``proc``."""

    proc: subprocess.Popen[str]

    @property
    def url(self) -> str:
        return str(self)


@contextmanager
def serve(connect: str, out: Path, profile: str, log: Path) -> Iterator[Served]:
    """The service as a user starts it (port 0); yields its URL (with the process); stopped by PID at the end
    (SIGTERM, as systemd and docker stop it). Also used by tests/service/test_browser.py."""
    env = {**os.environ, "SELFOSC_SERVE_TOKEN": TOKEN}
    with log.open("w", encoding="utf-8") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "selfosc_mav", "--connect-timeout", "5", "serve", "--connect", connect,
             "--http", "127.0.0.1:0", "--out", str(out), "--profile", profile],
            stdout=subprocess.PIPE, stderr=err, text=True, env=env,
        )  # fmt: skip
        lines: queue.Queue[str] = queue.Queue()
        assert proc.stdout is not None
        stdout = proc.stdout
        threading.Thread(target=lambda: [lines.put(line) for line in stdout], daemon=True).start()
        try:
            try:
                line = lines.get(timeout=60.0)
            except queue.Empty:
                pytest.fail(f"no 'serving on' line within 60 s; stderr: {log.read_text()}")
            match = re.search(r"serving on (http://\S+/)", line)
            assert match, line
            served = Served(match.group(1))
            served.proc = proc
            yield served
        finally:
            proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=30.0)
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def wait_for(client: httpx.Client, check: Callable[[dict[str, Any]], bool], timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        status: dict[str, Any] = client.get("/api/status").json()
        if check(status):
            return status
        assert time.monotonic() < deadline, status
        time.sleep(0.2)


def test_a_dry_run_over_http_follows_table_2(selfosc_sim: SimFactory, tmp_path: Path) -> None:
    sim = selfosc_sim("--profile", "falcon", lockstep=True, speedup=20, params_file=True)
    with serve(f"udpout:{sim.address}", tmp_path / "runs", "falcon", tmp_path / "serve.log") as url, \
            httpx.Client(base_url=url, timeout=30.0) as client:
        status = wait_for(client, lambda s: bool(s["link"]["connected"]), 30.0)
        assert status["vehicle"]["mode"] is not None
        refused = client.post("/api/runs", json={"axis": "yaw", "options": {"dry_run": True}})
        assert refused.status_code == 403  # no token
        started = client.post("/api/runs", json={"axis": "yaw", "options": {"dry_run": True, "arm": True}},
                              headers=HEADERS)
        assert started.status_code == 202, started.text
        run_id = started.json()["id"]
        events = read_events(client, f"/api/runs/{run_id}/events")
        states = [d["state"] for k, d in events if k == "state"]
        assert states[0] == "starting" and states[-1] == "done", states
        result = events[-1][1]
        assert result["error"] is None, result
        report = result["report"]
        exp1 = report["experiments"][0]
        # Paper Table 2, row 1 (x_a = 10°, C = 300 N·m): X_m 14°, ω 3.722 rad/s (as tests/integration/test_tune_udp)
        assert math.degrees(exp1["amplitude"]) == pytest.approx(14.0, rel=0.03)
        assert exp1["frequency_rad_s"] == pytest.approx(3.722, rel=0.03)
        assert report["model_choice"]["structure"] == "linear"
        assert report["written"] is False
        samples = [d for k, d in events if k == "sample"]
        assert len(samples) > 10
        assert max(abs(s["x"] - samples[0]["x"]) for s in samples) > 5.0  # it oscillated [deg]
        assert {s["u"] for s in samples if s["u"] is not None} >= {0.5, -0.5}  # C = 300 N·m of 600
        detail = client.get(f"/api/runs/{run_id}").json()
        assert detail["state"] == "done" and {f["kind"] for f in detail["files"]} >= {"report", "plot", "record"}
        plot = next(f for f in detail["files"] if f["kind"] == "plot")
        assert client.get(plot["url"]).content.startswith(b"\x89PNG")


def test_the_service_reconnects_when_the_vehicle_comes_back(selfosc_sim: SimFactory, tmp_path: Path) -> None:
    sim = selfosc_sim("--profile", "falcon", speedup=5)
    port = sim.port
    with serve(f"udpout:{sim.address}", tmp_path / "runs", "falcon", tmp_path / "serve.log") as url, \
            httpx.Client(base_url=url, timeout=30.0) as client:
        wait_for(client, lambda s: bool(s["link"]["connected"]), 30.0)
        wait_for(client, lambda s: "ATTITUDE" in s["vehicle"]["telemetry_hz"], 30.0)
        time.sleep(2.5)  # a whole rate window of arrivals
        rates = client.get("/api/status").json()["vehicle"]["telemetry_hz"]
        # SR0_EXTRA1 10 (params/sim-defaults.parm): 10 Hz of vehicle time, which arrive at 50 Hz of the host's
        # clock under --speedup 5; the status shows the vehicle's rate (median spacing of its time_boot_ms)
        assert rates["ATTITUDE"] == pytest.approx(10.0, rel=0.02), rates
        sim.stop()  # the vehicle goes away (power cycle)
        wait_for(client, lambda s: not s["link"]["connected"], 30.0)
        refused = client.post("/api/runs", json={"axis": "yaw"}, headers=HEADERS)
        assert refused.status_code == 503, refused.text
        selfosc_sim("--profile", "falcon", "--listen", f"127.0.0.1:{port}", speedup=5)  # back, same address
        status = wait_for(client, lambda s: bool(s["link"]["connected"]), 60.0)
        assert status["link"]["reconnects"] >= 1


def test_stop_mid_relay_releases_the_override(selfosc_sim: SimFactory, tmp_path: Path) -> None:
    sim = selfosc_sim("--profile", "falcon", lockstep=True, speedup=5, params_file=True)
    with serve(f"udpout:{sim.address}", tmp_path / "runs", "falcon", tmp_path / "serve.log") as url, \
            httpx.Client(base_url=url, timeout=30.0) as client:
        wait_for(client, lambda s: bool(s["link"]["connected"]), 30.0)
        run_id = client.post("/api/runs", json={"axis": "yaw", "options": {"arm": True}}, headers=HEADERS).json()["id"]
        stops: list[dict[str, Any]] = []

        def stop_in_the_relay(kind: str, data: dict[str, Any]) -> None:
            if kind == "progress" and data["phase"] == "relay" and data["cycles"] >= 1 and not stops:
                stops.append(client.post("/api/runs/current/stop", headers=HEADERS).json())

        result = read_events(client, f"/api/runs/{run_id}/events", on_event=stop_in_the_relay)[-1][1]
        assert stops == [{"stopped": True}]
        assert result["state"] == "stopped", result
        assert any("RC override released (confirmed by the vehicle)" in n for n in result["notes"]), result["notes"]
        assert client.get("/api/status").json()["run"] is None
        assert client.post("/api/runs/current/stop", headers=HEADERS).json() == {"stopped": False}


def test_sigterm_mid_run_stops_it_by_the_ctrl_c_path(selfosc_sim: SimFactory, tmp_path: Path) -> None:
    sim = selfosc_sim("--profile", "falcon", lockstep=True, speedup=5, params_file=True)
    out = tmp_path / "runs"
    with serve(f"udpout:{sim.address}", out, "falcon", tmp_path / "serve.log") as served, \
            httpx.Client(base_url=served.url, timeout=30.0) as client:
        wait_for(client, lambda s: bool(s["link"]["connected"]), 30.0)
        run_id = client.post("/api/runs", json={"axis": "yaw", "options": {"arm": True}}, headers=HEADERS).json()["id"]
        read_events(client, f"/api/runs/{run_id}/events", until="sample")  # the relay runs
        served.proc.terminate()  # docker stop / systemctl stop
        assert served.proc.wait(timeout=60.0) == 130
    record = json.loads((out / run_id / "run.json").read_text())
    assert record["state"] == "stopped", record
    assert any("confirmed by the vehicle" in n for n in record["notes"]), record["notes"]
