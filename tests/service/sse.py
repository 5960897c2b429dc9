"""Reading a text/event-stream in tests (TestClient or httpx)."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import httpx


def read_events(client: httpx.Client, url: str, until: str = "result", limit: int = 100_000,
                headers: dict[str, str] | None = None,
                on_event: Callable[[str, dict[str, Any]], None] | None = None) -> list[tuple[str, dict[str, Any]]]:
    """(event, data) of the stream at ``url`` up to and including the first ``until`` event (or its end);
    ``on_event`` sees each as it arrives."""
    events: list[tuple[str, dict[str, Any]]] = []
    kind, data = "message", ""
    with client.stream("GET", url, headers=headers) as response:
        assert response.status_code == 200, response.read()
        assert response.headers["content-type"].startswith("text/event-stream")
        for line in response.iter_lines():
            if line.startswith("event: "):
                kind = line.removeprefix("event: ")
            elif line.startswith("data: "):
                data = line.removeprefix("data: ")
            elif line == "" and data:
                events.append((kind, json.loads(data)))
                if on_event is not None:
                    on_event(*events[-1])
                if kind == until or len(events) >= limit:
                    break
                kind, data = "message", ""
    return events
