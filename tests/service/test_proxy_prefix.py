"""The service as BlueOS shows it: discovered by ``GET /register_service`` and served under its nginx route
``/extensionv2/selfoscmav/`` (tests/service/prefix_proxy.py copies that route's headers: Host without the port).

The real app (on the FakeLink FALCON plant, served by uvicorn on a free port) behind the proxy: the page, the API,
a run's event stream and its files all through the prefix, POSTs accepted from the proxy's origin and refused
from another; any request that leaves the prefix (an absolute ``/api`` URL) is recorded and fails the test.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urljoin

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient

from selfosc_mav.config import load_profile
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.service.app import TOKEN_HEADER, _origin_is, create_app
from selfosc_mav.service.blueos import proxy_prefix, registration
from tests.service.browser import chromium_page, require_browser, start_tune, wait_result
from tests.service.conftest import TOKEN, falcon_link
from tests.service.prefix_proxy import PrefixProxy
from tests.service.sse import read_events

#: BlueOS helper's ServiceMetadata (core/services/helper/main.py): the required strings, then the optional keys.
BLUEOS_REQUIRED = {"name", "description", "icon", "company", "version", "webpage", "api"}
BLUEOS_OPTIONAL = {"route", "new_page", "extra_query", "avoid_iframes", "sanitized_name", "works_in_relative_paths",
                   "extras"}


@contextmanager
def uvicorn_on_free_port(app: FastAPI) -> Iterator[int]:
    """``app`` served by uvicorn in a thread on 127.0.0.1:0 (lifespan on); yields the port; stopped at exit."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(64)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on", timeout_graceful_shutdown=2))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, name="uvicorn-test", daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20.0
        while not server.started:
            assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        yield int(sock.getsockname()[1])
    finally:
        server.should_exit = True
        thread.join(timeout=15.0)
        sock.close()


@dataclass
class Proxied:
    proxy: PrefixProxy
    out: Path

    @property
    def origin(self) -> str:
        return self.proxy.url.split("/extensionv2/")[0]


@pytest.fixture
def proxied(tmp_path: Path) -> Iterator[Proxied]:
    """The real service (the page of selfosc_mav/service/static) behind BlueOS's route for it."""
    def new_link() -> VehicleLink:
        return falcon_link()

    out = tmp_path / "runs"
    # allowed_hosts None: the service of the Dockerfile runs with --allow-remote (the vehicle's names are not known)
    app = create_app(new_link, out, load_profile("falcon"), url="fake:", token=TOKEN, read_gains=False)
    with uvicorn_on_free_port(app) as port:
        proxy = PrefixProxy("127.0.0.1", port, proxy_prefix()).start()
        try:
            yield Proxied(proxy, out)
        finally:
            proxy.stop()


def test_register_service_answers_what_blueos_parses() -> None:
    """The helper's probe: GET / answers (it lists only ports whose page answers), then GET /register_service
    parses as its ServiceMetadata; the name gives the route the prefix test uses."""
    meta = registration()
    assert BLUEOS_REQUIRED <= set(meta) <= BLUEOS_REQUIRED | BLUEOS_OPTIONAL
    assert all(isinstance(meta[k], str) for k in BLUEOS_REQUIRED)
    assert meta["name"] == "selfosc-mav" and meta["icon"].startswith("mdi-") and meta["version"] == "0.1.0"
    assert meta["works_in_relative_paths"] is True and meta["new_page"] is False
    assert proxy_prefix() == "/extensionv2/selfoscmav/"  # re.sub(r"[^a-z0-9]", "", name.lower()), helper main.py
    app = create_app(falcon_link, Path("unused"), load_profile("falcon"), token=TOKEN, read_gains=False)
    with TestClient(app, base_url="http://127.0.0.1:9180") as client:  # the helper asks 127.0.0.1:<port>
        assert client.get("/").status_code == 200
        answer = client.get("/register_service", headers={"Accept": "application/json"})
        assert answer.status_code == 200 and answer.json() == meta


def test_webpage_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SELFOSC_WEBPAGE", raising=False)
    assert registration()["webpage"] == ""  # unknown: an empty string, which BlueOS takes, not a made-up address
    monkeypatch.setenv("SELFOSC_WEBPAGE", "https://example.org/selfosc-mav")
    assert registration()["webpage"] == "https://example.org/selfosc-mav"


@pytest.mark.parametrize(("origin", "host", "same"), [
    ("http://127.0.0.1:8088", "127.0.0.1:8088", True),
    ("http://127.0.0.1:8089", "127.0.0.1:8088", False),  # another port named by the Host: another site
    ("http://192.168.2.2", "192.168.2.2", True),  # BlueOS on port 80, nginx's Host $host
    ("http://localhost:8080", "localhost", True),  # BlueOS through a tunnel: $host dropped the port
    ("http://LOCALHOST:8080", "localhost", True),  # host names are case-insensitive
    ("http://evil.example", "192.168.2.2", False),
    ("http://192.168.2.2.evil.example", "192.168.2.2", False),
    ("https://[::1]:8443", "[::1]:8443", True),
    ("http://[::1]:8443", "[::1]:8444", False),
    ("http://192.168.2.2:80", "192.168.2.2:80", True),
    ("http://192.168.2.2", "192.168.2.2:80", True),  # the scheme's default port
    ("null", "192.168.2.2", False),  # a sandboxed frame or a file:// page
    ("file://192.168.2.2", "192.168.2.2", False),
    ("http://192.168.2.2:99999", "192.168.2.2", False),  # malformed
])
def test_origin_rule(origin: str, host: str, same: bool) -> None:
    assert _origin_is(origin, host) is same


def test_page_api_events_and_files_through_the_prefix(proxied: Proxied) -> None:
    proxy = proxied.proxy
    with httpx.Client(timeout=30.0) as client:
        page = client.get(proxy.url)
        assert page.status_code == 200 and f'content="{TOKEN}"' in page.text
        assert 'src="static/app.js"' in page.text
        assert client.get(urljoin(proxy.url, "static/app.js")).status_code == 200
        deadline = time.monotonic() + 20.0
        while not client.get(urljoin(proxy.url, "api/status")).json()["link"]["connected"]:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        # Host reaches the service as "127.0.0.1" (no port), the browser's Origin names the proxy's port
        post = {TOKEN_HEADER: TOKEN, "Origin": proxied.origin}
        foreign = client.post(urljoin(proxy.url, "api/runs"), json={"axis": "yaw", "options": {"dry_run": True}},
                              headers={**post, "Origin": "http://evil.example"})
        assert foreign.status_code == 403, foreign.text
        started = client.post(urljoin(proxy.url, "api/runs"), json={"axis": "yaw", "options": {"dry_run": True}},
                              headers=post)
        assert started.status_code == 202, started.text
        run_id = started.json()["id"]
        events = read_events(client, urljoin(proxy.url, f"api/runs/{run_id}/events"))
        kinds = {kind for kind, _ in events}
        assert {"sample", "progress", "state", "result"} <= kinds
        assert events[-1][0] == "result" and events[-1][1]["state"] == "done"
        detail = client.get(urljoin(proxy.url, f"api/runs/{run_id}")).json()
        report = next(f for f in detail["files"] if f["kind"] == "report")
        assert not report["url"].startswith("/")  # relative to the page: resolves inside the prefix
        download = client.get(urljoin(proxy.url, report["url"]))
        assert download.status_code == 200 and download.json()["written"] is False
    forwarded_hosts = {headers["Host"] for _, _, headers in proxy.forwarded}
    assert forwarded_hosts == {"127.0.0.1"}  # as nginx's $host: the test covers the port-less Host
    assert proxy.outside == []


@pytest.mark.integration  # starts a browser process
@pytest.mark.timeout(180)
def test_page_in_a_browser_under_the_prefix(proxied: Proxied, request: pytest.FixtureRequest) -> None:
    """What the BlueOS sidebar's frame loads: the page under the prefix, a dry-run tune from Start to its result
    with the live view (the event stream through the proxy), the downloads; nothing asked outside the prefix."""
    require_browser()
    with chromium_page(proxied.proxy.url, request.node.name) as page:
        page.wait("the link up", lambda: "link up" in page.text("st-link"))
        run_id = start_tune(page, "yaw", dry_run=True, verify=False)
        verdict = wait_result(page, run_id, timeout_s=120)
        assert verdict.startswith("Dry run"), verdict
        page.wait("the live plot drawn from the stream", lambda: page.text("pg-cycles") not in ("", "—", "0"))
        page.wait("downloads in the history", lambda: {"JSON", "PARM"} <= {a.text for a in page.css("td.downloads a")})
        hrefs: list[Any] = [a.get_attribute("href") for a in page.css("td.downloads a")]
        assert all(str(h).startswith(proxied.proxy.url + "api/runs/") for h in hrefs), hrefs
        page.shot("result-under-prefix")
        assert page.severe_console_errors() == []
    assert proxied.proxy.outside == [], f"the page left the prefix: {proxied.proxy.outside}"
    posts = [path for method, path, _ in proxied.proxy.forwarded if method == "POST"]
    assert posts == ["/api/runs"]
