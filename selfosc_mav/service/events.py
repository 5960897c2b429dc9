"""The events of one run, kept for replay and handed to every subscriber (the page's server-sent events).

A run's worker thread :meth:`EventLog.publish`\\ es; any number of readers wait for what follows their cursor
(:meth:`EventLog.wait_after`). Nothing a reader does (or fails to do: a browser closed mid-run) reaches the
worker: publishing only appends under a lock and wakes the waiters. A late subscriber starts from cursor 0 and
gets the replay of what it missed; the log keeps every event but the oldest ``sample`` events beyond
:data:`MAX_SAMPLES` (the state, progress, log and result events are few and always kept).
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["MAX_SAMPLES", "Event", "EventLog", "format_sse"]

#: ``sample`` events kept for a late subscriber's replay: 20 minutes at the 20/s the run publishes at most.
MAX_SAMPLES = 24_000


@dataclass(frozen=True)
class Event:
    """One server-sent event: ``id`` increases by one per event of the run."""

    id: int
    kind: str
    data: dict[str, Any]


class EventLog:
    """Append-only events of one run, with blocking reads after a cursor."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._events: deque[Event] = deque()
        self._samples = 0
        self._next_id = 1
        self._closed = False

    def publish(self, kind: str, data: dict[str, Any]) -> Event:
        """Append an event (never blocks on a reader)."""
        with self._cond:
            event = Event(self._next_id, kind, _finite(data))
            self._next_id += 1
            self._events.append(event)
            if kind == "sample":
                self._samples += 1
                if self._samples > MAX_SAMPLES:
                    self._drop_oldest_sample()
            self._cond.notify_all()
            return event

    def close(self) -> None:
        """No more events: readers get what is left, then the end."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        with self._cond:
            return self._closed

    def after(self, cursor: int) -> list[Event]:
        """Every kept event with ``id > cursor``, oldest first."""
        with self._cond:
            return [e for e in self._events if e.id > cursor]

    def wait_after(self, cursor: int, timeout_s: float) -> tuple[list[Event], bool]:
        """Events after ``cursor`` (waiting up to ``timeout_s`` [s] for one), and whether the log has ended
        (closed and nothing after ``cursor`` left)."""
        with self._cond:
            self._cond.wait_for(lambda: self._closed or self._last_id() > cursor, timeout=timeout_s)
            events = [e for e in self._events if e.id > cursor]
            return events, self._closed and not events

    def last(self, kind: str) -> Event | None:
        """The newest event of ``kind`` (None if none)."""
        with self._cond:
            for event in reversed(self._events):
                if event.kind == kind:
                    return event
            return None

    def _last_id(self) -> int:
        return self._next_id - 1

    def _drop_oldest_sample(self) -> None:
        for i, event in enumerate(self._events):
            if event.kind == "sample":
                del self._events[i]
                self._samples -= 1
                return


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinity as None (JSON has neither; the page shows None as unknown)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def format_sse(event: Event) -> str:
    """The event in the text/event-stream wire format (``id``, ``event``, one ``data`` line of JSON)."""
    return f"id: {event.id}\nevent: {event.kind}\ndata: {json.dumps(event.data, allow_nan=False)}\n\n"
