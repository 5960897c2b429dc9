"""A stand-in for ``selfosc-mav serve`` that follows the web API contract, for a fast page-only browser test.

It serves the real page (``selfosc_mav/service/static``, the ``{{CSRF_TOKEN}}`` filled in) and answers the JSON
API and the run's server-sent events with made-up but well-formed data: a run is a sine oscillation and a relay
output streamed for ``run_s`` seconds, then the golden report ``tests/unit/golden/yaw-falcon-verify.json`` as
its result. No vehicle, no MAVLink, standard library only, so the page can be driven without the simulator.
The real service (selfosc_mav/service/) is what the end-to-end test drives; this stub only mirrors its contract:

* ``GET /`` and ``/static/<file>``; ``GET /api/status``; ``POST /api/runs`` (202, 409 run going, 422 bad axis or
  options, 403 without the ``X-Selfosc-Token`` header); ``GET /api/runs``, ``/api/runs/{id}``,
  ``/api/runs/{id}/events`` (SSE: sample, progress, state, log, result; every connection gets the run's whole
  history first, as an EventSource reconnect would need), ``/api/runs/{id}/files/{name}``;
  ``POST /api/runs/current/stop``; ``GET /api/backups``; ``POST /api/restore`` (needs ``confirm: true``).

Run it by hand: ``python -m tests.service.stub_api`` prints ``serving on http://127.0.0.1:PORT/``.
"""

from __future__ import annotations

import json
import math
import secrets
import struct
import threading
import time
import zlib
from datetime import UTC, datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "selfosc_mav" / "service" / "static"
GOLDEN = ROOT / "tests" / "unit" / "golden" / "yaw-falcon-verify.json"
TERMINAL = frozenset({"done", "failed", "stopped"})
OPTION_KEYS = frozenset({"dry_run", "verify", "arm", "omega0", "model_function", "dialect", "verify_step",
                         "nise_threshold", "revert_on_fail", "force"})
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".json": "application/json", ".png": "image/png",
                 ".parm": "text/plain; charset=utf-8", ".svg": "image/svg+xml"}
BACKUP_NAME = "backup-falcon-yaw-20261216T200000Z.parm"
OLD_GAINS = {"IPD_YAW_KI": 0.2, "IPD_YAW_KP": 0.5, "IPD_YAW_KD": 0.1, "IPD_YAW_KNL": 0.0, "IPD_YAW_RLIM": 0.0,
             "IPD_YAW_FF": 0.0}


def tiny_png(width: int = 64, height: int = 32) -> bytes:
    """A small grey PNG (the stand-in for a run's verification plot)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = b"".join(b"\x00" + bytes([160]) * width for _ in range(height))
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def backup_text() -> bytes:
    """A backup as selfosc-mav writes one: a commented header, then NAME VALUE lines."""
    return ("# selfosc-mav parameter backup\n# dialect: ipd\n"
            + "".join(f"{k:<12} {v}\n" for k, v in OLD_GAINS.items())).encode()


def now_utc() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


class StubRun:
    """One made-up run: its events so far (for SSE replay), its state, its files."""

    def __init__(self, run_id: str, axis: str, options: dict[str, Any], run_s: float) -> None:
        self.id, self.axis, self.options, self.run_s = run_id, axis, options, run_s
        self.state = "starting"
        self.started_utc, self.finished_utc = now_utc(), None
        self.events: list[tuple[str, dict[str, Any]]] = []
        self.report: dict[str, Any] | None = None
        self.error: str | None = None
        self.stop_asked = threading.Event()
        self.changed = threading.Condition()
        self.files: dict[str, bytes] = {}

    def emit(self, kind: str, data: dict[str, Any]) -> None:
        with self.changed:
            self.events.append((kind, data))
            if kind == "state":
                self.state = data["state"]
            self.changed.notify_all()

    def run(self) -> None:
        """Stream the oscillation; then the result (or ``stopped`` at once when asked)."""
        self.emit("state", {"state": "running"})
        self.emit("log", {"level": "INFO", "message": f"{self.axis}: relay experiment 1 of 1"})
        t, dt, period = 0.0, 0.02, 1.6
        while t < self.run_s:
            if self.stop_asked.wait(dt / 2):
                self.emit("log", {"level": "WARNING", "message": "stopped by the pilot: override released"})
                self.error = "stopped by the pilot"
                self.finished_utc = now_utc()
                self.emit("state", {"state": "stopped"})
                return
            x = 13.8 * math.sin(2 * math.pi * t / period)  # display units, as the service sends: degrees
            u = 0.5 if math.cos(2 * math.pi * t / period) > 0 else -0.5
            self.emit("sample", {"t": round(t, 3), "x": x, "u": u, "experiment": 1})
            if int(t / dt) % 10 == 0:
                self.emit("progress", {"experiment": 1, "experiments": 1, "cycles": int(t / period),
                                       "x_m": 13.8 if t > period else None, "unit": "°",
                                       "period_s": period if t > period else None,
                                       "time_left_s": round(self.run_s - t, 2), "phase": "relay"})
            t += dt
        self.emit("state", {"state": "writing"})
        report = json.loads(GOLDEN.read_text().replace("<out>/", "").replace("<stamp>", "20261216T200000Z"))
        report["started_utc"] = self.started_utc
        if self.options.get("dry_run"):
            report["params_written"], report["written"], report["verification"] = {}, False, None
            report["notes"] = [*report["notes"], "dry run: nothing written"]
        self.report = report
        stem = f"yaw-{self.id}"
        self.files = {f"{stem}.json": json.dumps(report).encode(), f"{stem}.png": tiny_png(),
                      BACKUP_NAME: backup_text()}
        self.finished_utc = now_utc()
        self.emit("result", {"report": report})
        self.emit("state", {"state": "done"})

    def summary(self) -> dict[str, Any]:
        text = None
        if self.report is not None:
            text = f"{self.axis}: {self.report['model']} model, NISE {self.report['verification'] and 'checked'}"
        verdict = code = words = None
        if self.state == "done" and self.report is not None:  # tune.verdict_of, as the service says it
            passed = (self.report.get("verification") or {}).get("passed", True)
            verdict = "unchanged" if not self.report["written"] else "tuned" if passed else "kept_short"
            code, words = {"tuned": (0, "tuned"), "kept_short": (3, "new gains kept"),
                           "unchanged": (4, "nothing changed")}[verdict]
        elif self.state in TERMINAL:
            code, words = (130, "stopped") if self.state == "stopped" else (1, "error")
        return {"id": self.id, "axis": self.axis, "state": self.state, "started_utc": self.started_utc,
                "finished_utc": self.finished_utc, "exit": words, "verdict": verdict, "exit_code": code,
                "summary": text}

    def detail(self) -> dict[str, Any]:
        kinds = {".json": "report", ".png": "plot", ".parm": "backup"}
        files = [{"name": n, "kind": kinds[Path(n).suffix], "url": f"api/runs/{self.id}/files/{n}"}
                 for n in self.files]
        notes = self.report["notes"] if self.report else []
        return {**self.summary(), "report": self.report, "files": files, "notes": notes, "error": self.error}


class StubService:
    """The stub's state: one run at a time, the runs so far, the backups, the token."""

    def __init__(self, run_s: float = 3.0) -> None:
        self.token = secrets.token_urlsafe(16)
        self.run_s = run_s
        # An earlier run whose backup is there to restore, named as the service names backups: "RUN/FILE"
        earlier = StubRun("0000", "yaw", {}, 0.0)
        earlier.state, earlier.finished_utc, earlier.error = "failed", now_utc(), "an earlier run (stub)"
        earlier.files = {BACKUP_NAME: backup_text()}
        self.runs: list[StubRun] = [earlier]
        self.restored: list[str] = []
        self.connected = True  # False: the link is down (the page must refuse Start and say why)
        self.lock = threading.Lock()

    def current(self) -> StubRun | None:
        return next((r for r in self.runs if r.state not in TERMINAL), None)

    def status(self) -> dict[str, Any]:
        run = self.current()
        return {"link": {"url": "udpout:127.0.0.1:14550", "connected": self.connected,
                         "last_heartbeat_age_s": 0.4 if self.connected else 12.0, "reconnects": 0 if self.connected
                         else 1, "error": None if self.connected else "no heartbeat for 12 s"},
                "vehicle": {"armed": True, "mode": "MANUAL", "heading_deg": 12.5, "depth_m": 5.02,
                            "telemetry_hz": {"ATTITUDE": 199.8, "GLOBAL_POSITION_INT": 49.9}, "dialect": "ipd",
                            "gains": OLD_GAINS},
                "run": None if run is None else {"id": run.id, "axis": run.axis, "state": run.state,
                                                  "started_utc": run.started_utc}}

    def start(self, body: Any) -> tuple[int, dict[str, Any]]:
        if not isinstance(body, dict):
            return 422, {"error": f"the body must be a JSON object, got {body!r}"}
        if body.get("axis") not in ("yaw", "depth"):
            return 422, {"error": f"axis must be 'yaw' or 'depth', got {body.get('axis')!r}"}
        options = body.get("options", {})
        if not isinstance(options, dict) or set(options) - OPTION_KEYS:
            unknown = sorted(set(options) - OPTION_KEYS) if isinstance(options, dict) else options
            return 422, {"error": f"unknown options: {unknown}"}
        with self.lock:
            if self.current() is not None:
                return 409, {"error": "a run is going: stop it or wait for it to end"}
            run = StubRun(f"{len(self.runs):04d}", body["axis"], options, self.run_s)
            self.runs.append(run)
        threading.Thread(target=run.run, daemon=True).start()
        return 202, {"id": run.id}

    def find(self, run_id: str) -> StubRun | None:
        return next((r for r in self.runs if r.id == run_id), None)

    def backups(self) -> list[dict[str, Any]]:
        return [{"name": f"0000/{BACKUP_NAME}", "axis": "yaw", "created_utc": "2026-12-16T20:00:00Z",
                 "params": len(OLD_GAINS), "dialect": "ipd", "made_for": "tune yaw"}]


class Handler(BaseHTTPRequestHandler):
    server: StubServer

    def log_message(self, format: str, *args: Any) -> None:  # quiet: the test log shows what matters
        return

    def send(self, code: int, body: bytes, content_type: str = "application/json") -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def json(self, code: int, data: Any) -> None:
        self.send(code, json.dumps(data).encode())

    def do_GET(self) -> None:
        svc, path = self.server.service, self.path.split("?")[0]
        parts = [p for p in path.split("/") if p]
        if path == "/":
            page = (STATIC / "index.html").read_text().replace("{{CSRF_TOKEN}}", svc.token)
            self.send(200, page.encode(), CONTENT_TYPES[".html"])
        elif parts[:1] == ["static"] and len(parts) == 2 and (STATIC / parts[1]).is_file():
            file = STATIC / parts[1]
            self.send(200, file.read_bytes(), CONTENT_TYPES.get(file.suffix, "application/octet-stream"))
        elif path == "/api/status":
            self.json(200, svc.status())
        elif path == "/api/runs":
            self.json(200, [r.summary() for r in reversed(svc.runs)])
        elif path == "/api/backups":
            self.json(200, svc.backups())
        elif parts[:2] == ["api", "runs"] and len(parts) >= 3 and (run := svc.find(parts[2])) is not None:
            if len(parts) == 3:
                self.json(200, run.detail())
            elif parts[3:] == ["events"]:
                self.stream(run)
            elif parts[3:4] == ["files"] and len(parts) == 5 and parts[4] in run.files:
                self.send(200, run.files[parts[4]], CONTENT_TYPES.get(Path(parts[4]).suffix, "text/plain"))
            else:
                self.json(404, {"error": f"no such resource: {path}"})
        else:
            self.json(404, {"error": f"no such resource: {path}"})

    def stream(self, run: StubRun) -> None:
        """Server-sent events: the run's history, then what comes, until it ends or the browser goes."""
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        sent = 0
        try:
            while True:
                with run.changed:
                    if sent == len(run.events) and run.state not in TERMINAL:
                        run.changed.wait(0.5)
                    batch = run.events[sent:]
                sent += len(batch)
                if self.server.drop_streams.is_set():  # the test's way to cut the stream mid-run
                    self.server.drop_streams.clear()
                    return
                for kind, data in batch:
                    self.wfile.write(f"event: {kind}\ndata: {json.dumps(data)}\n\n".encode())
                self.wfile.flush()
                if not batch and run.state in TERMINAL:
                    return
        except (BrokenPipeError, ConnectionResetError):
            return

    def do_POST(self) -> None:
        svc, path = self.server.service, self.path.split("?")[0]
        length = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(length) if length else b""
        if self.headers.get("X-Selfosc-Token") != svc.token:
            self.json(403, {"error": "missing or wrong X-Selfosc-Token (cross-site request?)"})
            return
        try:
            body = json.loads(raw) if raw else {}
        except json.JSONDecodeError as exc:
            self.json(422, {"error": f"body is not JSON: {exc}"})
            return
        if path == "/api/runs":
            self.json(*svc.start(body))
        elif path == "/api/runs/current/stop":
            run = svc.current()
            if run is not None:
                run.stop_asked.set()
            self.json(200, {"stopped": run is not None})
        elif path == "/api/restore":
            names = {b["name"] for b in svc.backups()}
            if not isinstance(body, dict) or body.get("backup") not in names:
                self.json(404, {"error": f"no such backup: {body.get('backup') if isinstance(body, dict) else body!r}"})
            elif body.get("confirm") is not True:
                self.json(422, {"error": "restore needs \"confirm\": true"})
            else:
                svc.restored.append(body["backup"])
                self.json(200, {"restored": body["backup"], "params": OLD_GAINS})
        else:
            self.json(404, {"error": f"no such resource: {path}"})


class StubServer(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, service: StubService, host: str = "127.0.0.1", port: int = 0) -> None:
        super().__init__((host, port), Handler)
        self.service = service
        self.drop_streams = threading.Event()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host!s}:{port}/"


def start(run_s: float = 3.0) -> StubServer:
    """A stub serving in a background thread (``.url``; ``.shutdown()`` to end it)."""
    server = StubServer(StubService(run_s))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


if __name__ == "__main__":
    stub = start(run_s=10.0)
    print(f"serving on {stub.url}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        stub.shutdown()
