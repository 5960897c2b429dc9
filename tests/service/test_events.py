"""The run's event log: replay for late readers, bounded samples, JSON without NaN."""

from __future__ import annotations

import math
import threading

import pytest

from selfosc_mav.service import events as events_module
from selfosc_mav.service.events import EventLog, format_sse


def test_a_late_reader_gets_everything_then_the_end() -> None:
    log = EventLog()
    log.publish("state", {"state": "starting"})
    log.publish("sample", {"t": 0.0, "x": math.nan, "u": None, "experiment": 1})
    log.close()
    got, ended = log.wait_after(0, timeout_s=0.1)
    assert [e.kind for e in got] == ["state", "sample"] and not ended
    assert got[1].data["x"] is None  # NaN has no JSON: unknown
    assert format_sse(got[0]) == 'id: 1\nevent: state\ndata: {"state": "starting"}\n\n'
    assert log.wait_after(2, timeout_s=0.1) == ([], True)


def test_a_reader_waits_for_the_next_event() -> None:
    log = EventLog()
    threading.Timer(0.05, lambda: log.publish("log", {"level": "INFO", "message": "hi"})).start()
    got, ended = log.wait_after(0, timeout_s=5.0)
    assert [e.kind for e in got] == ["log"] and not ended


def test_old_samples_go_but_nothing_else(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(events_module, "MAX_SAMPLES", 3)
    log = EventLog()
    log.publish("state", {"state": "running"})
    for i in range(5):
        log.publish("sample", {"t": float(i)})
    kept = log.after(0)
    assert [e.kind for e in kept] == ["state", "sample", "sample", "sample"]
    assert [e.data["t"] for e in kept[1:]] == [2.0, 3.0, 4.0]
