"""The service app against the FakeLink: a client with the token, the out folder, the fake vehicle."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from selfosc_mav.axes import Axis
from selfosc_mav.config import load_profile
from selfosc_mav.link.base import Sample, VehicleLink
from selfosc_mav.service.app import TOKEN_HEADER, create_app
from tests.support.fake_link import FakeLink, FakePlant

TOKEN = "test-token"
HEADERS = {TOKEN_HEADER: TOKEN}
PAGE = '<!doctype html><meta name="selfosc-token" content="{{CSRF_TOKEN}}"><title>selfosc-mav</title>'


class GatedLink(FakeLink):
    """A FakeLink whose samples wait while ``gate`` is clear (a run that stays in the relay phase)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.gate = threading.Event()
        self.gate.set()
        self.samples_seen = threading.Event()

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        self.samples_seen.set()
        while not self.gate.wait(0.01):
            pass
        return super().next_sample(axis, timeout_s)


def falcon_link(cls: type[GatedLink] = GatedLink, **kwargs: Any) -> GatedLink:
    # the true models of paper Tables 1 and 3 behind 600 N·m / 400 N full-scale commands (as tests/unit)
    return cls(
        yaw=FakePlant(alpha=80.0, k_lin=300.0, k_quad=10.0, full_scale=600.0),
        heave=FakePlant(alpha=130.0, k_lin=200.0, k_quad=20.0, delta=10.0, full_scale=400.0, x0=-5.0),
        sample_rate_hz=200.0, armed=True, **kwargs,
    )


@dataclass
class Service:
    client: TestClient
    out: Path
    links: list[GatedLink]

    @property
    def link(self) -> GatedLink:
        return self.links[-1]

    def post(self, path: str, body: Any = None, headers: dict[str, str] | None = None) -> Any:
        return self.client.post(path, json=body, headers=HEADERS if headers is None else headers)

    def wait_state(self, run_id: str, states: set[str], timeout_s: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            run = self.client.get(f"/api/runs/{run_id}").json()
            if run["state"] in states:
                return run  # type: ignore[no-any-return]
            assert time.monotonic() < deadline, f"run {run_id} still {run['state']}"
            time.sleep(0.05)

    def wait_connected(self, timeout_s: float = 30.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.client.get("/api/status").json()
            if status["link"]["connected"]:
                return status  # type: ignore[no-any-return]
            assert time.monotonic() < deadline, f"never connected: {status}"
            time.sleep(0.05)


ServiceFactory = Callable[..., Service]


@pytest.fixture
def service_factory(tmp_path: Path) -> Iterator[ServiceFactory]:
    """``service_factory(factory=None, read_gains=False, allowed_hosts=None)``: a started app on falcon FakeLinks
    (one per connect)."""
    static = tmp_path / "static"
    static.mkdir()
    (static / "index.html").write_text(PAGE, encoding="utf-8")
    (static / "app.js").write_text("// page script\n", encoding="utf-8")
    clients: list[TestClient] = []

    def make(factory: Callable[[], VehicleLink] | None = None, read_gains: bool = False,
             profile: str = "falcon", allowed_hosts: frozenset[str] | None = None) -> Service:
        out = tmp_path / "runs"
        links: list[GatedLink] = []

        def new_link() -> VehicleLink:
            link = falcon_link()
            links.append(link)
            return link

        app = create_app(factory or new_link, out, load_profile(profile), url="fake:", token=TOKEN,
                         read_gains=read_gains, static_dir=static, allowed_hosts=allowed_hosts)
        client = TestClient(app, base_url="http://testserver" if allowed_hosts is None else "http://localhost:8088")
        client.__enter__()
        clients.append(client)
        service = Service(client, out, links)
        if factory is None:
            service.wait_connected()
        return service

    try:
        yield make
    finally:
        for client in clients:
            client.__exit__(None, None, None)


@pytest.fixture
def service(service_factory: ServiceFactory) -> Service:
    return service_factory()


class PausingLink(GatedLink):
    """A GatedLink that closes its gate at the fifth sample after a parameter was written (in the verification
    step), once; ``paused`` tells when."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.paused = threading.Event()
        self.after_writes = 0

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        if self.param_writes and not self.paused.is_set():
            self.after_writes += 1
            if self.after_writes == 5:  # a few samples into the step
                self.gate.clear()
                self.paused.set()
        return super().next_sample(axis, timeout_s)
