"""The web service's HTTP side: the page, the JSON API, the run events (server-sent events).

:func:`create_app` builds the FastAPI app from a link factory and an out folder; ``selfosc-mav serve``
(:mod:`selfosc_mav.cli_serve`) runs it with uvicorn. The API (every error is ``{"error": message}``):

=====================================  =========================================================================
``GET /``                              the page (``static/index.html``, ``{{CSRF_TOKEN}}`` replaced by the token)
``GET /register_service``              BlueOS's sidebar entry (:mod:`selfosc_mav.service.blueos`)
``GET /api/status``                    link, vehicle, current run
``POST /api/runs``                     ``{"axis", "options"}`` → 202 ``{"id"}``; 409 a run is going, 422 bad
                                       axis or options, 503 no vehicle heartbeat
``GET /api/runs``                      every run in the out folder, newest first
``GET /api/runs/{id}``                 state, verdict, exit_code, exit, report, files (each with a page-relative
                                       ``url``), notes, error
``GET /api/runs/{id}/events``          ``text/event-stream``: replay of what was missed, then live
``POST /api/runs/current/stop``        ``{"stopped": bool}`` (the Ctrl-C path; always 200)
``GET /api/runs/{id}/files/{name}``    a file the run produced (404 for any other name)
``GET /api/backups``                   the backups in the out folder
``POST /api/restore``                  ``{"backup", "confirm": true}``; 400 no confirm / malformed, 404 unknown,
                                       409 a run is going, 422 another vehicle / foreign file
=====================================  =========================================================================

Cross-site protection of every POST: the header ``X-Selfosc-Token`` must carry the per-process token the page
was served with (another site's page cannot read it), and a request whose ``Origin`` is not this host or that a
browser marks ``Sec-Fetch-Site: cross-site`` is refused (403).

Every URL the page and the API hand out is relative (``api/runs/...``, ``static/...``), so the service also works
under a reverse proxy's path prefix (BlueOS: ``/extensionv2/selfoscmav/``) without knowing the prefix.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlsplit

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from selfosc_mav.config import VehicleProfile
from selfosc_mav.errors import ConfigError, LinkError, SelfOscError
from selfosc_mav.service.blueos import registration
from selfosc_mav.service.events import EventLog, format_sse
from selfosc_mav.service.history import backup_path, list_backups, list_runs, run_detail, run_file, run_files
from selfosc_mav.service.options import parse_request
from selfosc_mav.service.restoring import RestoreRefused, check_file, restore_file
from selfosc_mav.service.runs import RunConflict, RunManager, VehicleNotReady
from selfosc_mav.service.status import LinkFactory, LinkHolder

__all__ = ["LOOPBACK_HOSTS", "STATIC_DIR", "TOKEN_HEADER", "create_app"]

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).parent / "static"
TOKEN_HEADER = "X-Selfosc-Token"
TOKEN_PLACEHOLDER = "{{CSRF_TOKEN}}"
#: How long one wait for run events lasts before the stream checks the client is still there [s].
EVENT_WAIT_S = 0.5
#: A comment line this often keeps proxies from closing a quiet stream [s].
KEEPALIVE_S = 15.0


class ApiError(Exception):
    """An HTTP error answered as ``{"error": message}``."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def create_app(link_factory: LinkFactory, out_dir: Path, profile: VehicleProfile, *, url: str = "",
               token: str | None = None, read_gains: bool = True, static_dir: Path = STATIC_DIR,
               allowed_hosts: frozenset[str] | None = None) -> FastAPI:
    """The service: holds the link of ``link_factory`` (connected and watched from startup to shutdown), runs
    tunes of ``profile`` into ``out_dir``, serves the page of ``static_dir``. ``token`` (default: a fresh random
    one) guards the POSTs. ``allowed_hosts``: the host names a request's ``Host`` header may carry (None: any);
    a service on loopback takes only loopback names, so a page of another site whose name was made to point at
    127.0.0.1 (DNS rebinding) cannot read the token."""
    holder = LinkHolder(link_factory, url, gains=read_gains)
    manager = RunManager(holder, out_dir, profile)
    csrf = token or secrets.token_urlsafe(32)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        holder.start()
        try:
            yield
        finally:
            await asyncio.to_thread(manager.close)
            await asyncio.to_thread(holder.close)

    app = FastAPI(title="selfosc-mav", lifespan=lifespan, docs_url=None, redoc_url=None, openapi_url=None)
    app.state.holder, app.state.manager, app.state.token, app.state.out_dir = holder, manager, csrf, out_dir

    @app.middleware("http")
    async def _host_check(request: Request, call_next: Any) -> Any:
        host = _host_name(request.headers.get("host", ""))
        if allowed_hosts is not None and host not in allowed_hosts:
            return JSONResponse({"error": f"host {host!r} refused: this service answers to "
                                          f"{', '.join(sorted(allowed_hosts))}"}, status_code=403)
        return await call_next(request)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"error": exc.message}, status_code=exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code)

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("%s %s failed", request.method, request.url.path)
        return JSONResponse({"error": f"internal error: {exc!r}"}, status_code=500)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"error": str(exc.errors())}, status_code=422)

    def check_post(request: Request) -> None:
        given = request.headers.get(TOKEN_HEADER)
        if not given or not secrets.compare_digest(given.encode(), csrf.encode()):
            raise ApiError(403, f"missing or wrong {TOKEN_HEADER} header: reload the page")
        origin = request.headers.get("origin")
        host = request.headers.get("host") or ""
        # behind a reverse proxy the page's origin is the proxy's host, which it forwards (X-Forwarded-Host, or
        # the Host itself: BlueOS's nginx route sets Host $host)
        forwarded = (request.headers.get("x-forwarded-host") or "").split(",")[0].strip()
        if origin is not None and not any(_origin_is(origin, h) for h in (host, forwarded) if h):
            raise ApiError(403, f"cross-origin request from {origin!r} refused (this service is {host!r})")
        if request.headers.get("sec-fetch-site") == "cross-site":
            raise ApiError(403, "cross-site request refused (Sec-Fetch-Site: cross-site)")

    async def json_body(request: Request) -> Any:
        try:
            return await request.json()
        except ValueError as exc:
            raise ApiError(400, f"the request body is not JSON: {exc}") from None

    # -- the page ----------------------------------------------------------------------------------------------

    @app.get("/register_service")
    def register_service() -> dict[str, Any]:
        """BlueOS's helper asks this to list the service in the sidebar (:mod:`selfosc_mav.service.blueos`)."""
        return registration()

    @app.get("/", response_class=HTMLResponse)
    def index() -> HTMLResponse:
        page = static_dir / "index.html"
        try:
            text = page.read_text(encoding="utf-8")
        except OSError as exc:
            raise ApiError(500, f"the page {page} is missing: {exc.strerror}") from None
        return HTMLResponse(text.replace(TOKEN_PLACEHOLDER, csrf), headers={"Cache-Control": "no-store"})

    if static_dir.is_dir():
        app.mount("/static", StaticFiles(directory=static_dir), name="static")

    # -- status and runs -------------------------------------------------------------------------------------

    @app.get("/api/status")
    def status() -> dict[str, Any]:
        run = manager.current
        return {**holder.status(), "run": run.brief() if run is not None else None}

    @app.post("/api/runs", status_code=202)
    async def start_run(request: Request) -> dict[str, Any]:
        check_post(request)
        body = await json_body(request)
        try:
            axis, options = parse_request(body)
        except ConfigError as exc:
            raise ApiError(422, str(exc)) from None
        try:
            run = await asyncio.to_thread(manager.start, axis, options)
        except RunConflict as exc:
            raise ApiError(409, str(exc)) from None
        except VehicleNotReady as exc:
            raise ApiError(503, str(exc)) from None
        except ConfigError as exc:
            raise ApiError(422, str(exc)) from None
        return {"id": run.id}

    @app.get("/api/runs")
    def runs() -> list[dict[str, Any]]:
        live = {}
        current = manager.current
        if current is not None:
            live[current.id] = current.brief()
        return list_runs(out_dir, live)

    @app.post("/api/runs/current/stop")
    def stop(request: Request) -> dict[str, bool]:
        check_post(request)
        return {"stopped": manager.stop()}

    @app.get("/api/runs/{run_id}")
    def run(run_id: str) -> dict[str, Any]:
        live = manager.get(run_id)
        files = [{"name": f.name, "kind": f.kind, "url": f"api/runs/{quote(run_id)}/files/{quote(f.name)}"}
                 for f in run_files(out_dir, run_id) or []]
        if live is not None:  # this process's run: its memory is the newest word
            return {**live.brief(), "report": live.report, "files": files, "notes": live.notes, "error": live.error}
        detail = run_detail(out_dir, run_id)
        if detail is None:
            raise ApiError(404, f"no run {run_id!r} in {out_dir}")
        return {**detail, "files": files}

    @app.get("/api/runs/{run_id}/events")
    def events(run_id: str, request: Request) -> StreamingResponse:
        live = manager.get(run_id)
        if live is not None:
            log = live.events
        else:
            detail = run_detail(out_dir, run_id)
            if detail is None:
                raise ApiError(404, f"no run {run_id!r} in {out_dir}")
            log = _finished_log(detail)
        cursor = _last_event_id(request)
        return StreamingResponse(_stream(log, cursor, request), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    @app.get("/api/runs/{run_id}/files/{name}")
    def download(run_id: str, name: str) -> FileResponse:
        path = run_file(out_dir, run_id, name)
        if path is None:
            raise ApiError(404, f"run {run_id!r} has no file {name!r}")
        media = "application/json" if name.endswith((".json", ".jsonl")) else None
        if name.endswith(".parm"):
            media = "text/plain"
        return FileResponse(path, media_type=media, filename=name)

    # -- backups -------------------------------------------------------------------------------------------

    @app.get("/api/backups")
    def backups() -> list[dict[str, Any]]:
        return list_backups(out_dir)

    @app.post("/api/restore")
    async def restore(request: Request) -> dict[str, Any]:
        check_post(request)
        body = await json_body(request)
        if not isinstance(body, dict) or not isinstance(body.get("backup"), str):
            raise ApiError(400, "the body must be {\"backup\": NAME, \"confirm\": true}")
        name = body["backup"]
        unknown = sorted(set(body) - {"backup", "confirm"})
        if unknown:
            raise ApiError(400, f"unknown key(s) {', '.join(unknown)}: the body is {{\"backup\", \"confirm\"}}")
        if body.get("confirm") is not True:
            raise ApiError(400, f"restoring {name} writes parameters to the vehicle: confirm it with "
                                "\"confirm\": true; nothing written")
        path = backup_path(out_dir, name)
        if path is None:
            raise ApiError(404, f"no backup {name!r} in {out_dir}")
        try:
            check_file(path, name)
        except RestoreRefused as exc:
            raise ApiError(exc.status, str(exc)) from None
        if manager.current is not None:
            raise ApiError(409, f"run {manager.current.id} is going: restore after it ends; nothing written")
        if holder.user == "restore":
            raise ApiError(409, "another restore is writing parameters; nothing written")
        return await asyncio.to_thread(_restore, holder, path, name, out_dir)

    return app


def _restore(holder: LinkHolder, path: Path, name: str, out_dir: Path) -> dict[str, Any]:
    try:
        with holder.using("restore") as link:
            return restore_file(link, path, name, out_dir)
    except TimeoutError as exc:
        raise ApiError(409, f"{exc}; nothing written") from None
    except RestoreRefused as exc:
        raise ApiError(exc.status, str(exc)) from None
    except ConfigError as exc:
        raise ApiError(422, str(exc)) from None
    except LinkError as exc:
        raise ApiError(503, f"vehicle not ready: {exc}; nothing written") from None
    except SelfOscError as exc:  # a write or the read-back failed: it put back what it changed
        raise ApiError(502, f"restore of {name} failed: {exc}") from None


def _origin_is(origin: str, host: str) -> bool:
    """Whether a request's ``Origin`` is the site of the ``Host`` (or forwarded host) ``host``: the same name, and
    the same port when ``host`` names one. A host without a port matches the name on any port, because nginx's
    ``proxy_set_header Host $host`` (BlueOS's route to an extension, helper ``setup_nginx_route``) forwards the
    name only: a page at http://localhost:8080/extensionv2/... (BlueOS through a tunnel) reaches the service
    with ``Host: localhost``. The token, which only the page has, is the guard; this is the second one."""
    try:
        parts = urlsplit(origin)
        origin_port = parts.port or {"http": 80, "https": 443}.get(parts.scheme)
    except ValueError:  # a malformed port
        return False
    name = (parts.hostname or "").lower()
    if not name or parts.scheme not in ("http", "https"):
        return False  # "null" (a sandboxed frame, a file:// page) or another scheme: not this site
    host_name = _host_name(host).lower()
    port_text = host.rpartition("]")[2] if host.startswith("[") else host
    port_text = port_text.rpartition(":")[2] if ":" in port_text else ""
    if host_name != name:
        return False
    return not port_text or (port_text.isdigit() and int(port_text) == origin_port)


def _host_name(host: str) -> str:
    """The name of a ``Host`` header, without the port (``[::1]:8088`` → ``::1``)."""
    if host.startswith("["):
        return host[1:].partition("]")[0]
    return host.rpartition(":")[0] if host.count(":") == 1 else host


#: The Host names of a service bound to loopback.
LOOPBACK_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})


def _last_event_id(request: Request) -> int:
    """Where a reconnecting EventSource left off (its ``Last-Event-ID``), else 0: the whole replay."""
    text = request.headers.get("last-event-id") or request.query_params.get("after") or "0"
    try:
        return max(int(text), 0)
    except ValueError:
        return 0


def _finished_log(detail: dict[str, Any]) -> EventLog:
    """The events a finished run of the history still has: its state and its result."""
    log = EventLog()
    log.publish("state", {"state": detail.get("state")})
    log.publish("result", {"state": detail.get("state"), "report": detail.get("report"), "summary": None,
                           "error": detail.get("error"), "exit": detail.get("exit"), "verdict": detail.get("verdict"),
                           "exit_code": detail.get("exit_code"), "notes": detail.get("notes")})
    log.close()
    return log


async def _stream(log: EventLog, cursor: int, request: Request) -> AsyncIterator[str]:
    """The events after ``cursor`` as they come, until the run's log ends or the client goes (the run never
    waits for a client: the log only keeps what was published)."""
    quiet = 0.0
    while True:
        events, ended = await asyncio.to_thread(log.wait_after, cursor, EVENT_WAIT_S)
        for event in events:
            yield format_sse(event)
        if events:
            cursor = events[-1].id
            quiet = 0.0
        if ended:
            return
        if await request.is_disconnected():
            return
        quiet += EVENT_WAIT_S
        if quiet >= KEEPALIVE_S:
            quiet = 0.0
            yield ": keep-alive\n\n"
