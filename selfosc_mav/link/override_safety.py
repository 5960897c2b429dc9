"""The safety net under every RC override: signals deferred during a release, and a release at exit.

* SIGINT/SIGTERM arriving during a release are deferred to its end (main thread only, :func:`signals_deferred`),
  so a second signal cannot cut it short.
* While an :class:`~selfosc_mav.link.override.OverrideSession` is active in the main thread, SIGTERM raises
  :class:`Terminated` (a KeyboardInterrupt subclass) in the main thread, so the ``with`` block unwinds and
  releases.
* A process-wide ``atexit`` safety net releases whatever a live
  :class:`~selfosc_mav.link.override_keeper.OverrideKeeper` or session still holds (:func:`register_for_atexit`).
"""

from __future__ import annotations

import atexit
import logging
import signal
import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from types import FrameType
from typing import Any, Protocol

log = logging.getLogger(__name__)


class _Releasable(Protocol):
    def _safety_release(self) -> None: ...


_live: weakref.WeakSet[Any] = weakref.WeakSet()
_atexit_lock = threading.Lock()
_atexit_registered = False


def register_for_atexit(obj: _Releasable) -> None:
    """Have the atexit safety net release ``obj`` (``obj._safety_release()``) if it is still alive at exit."""
    global _atexit_registered
    with _atexit_lock:
        _live.add(obj)
        if not _atexit_registered:
            atexit.register(_release_all_at_exit)
            _atexit_registered = True


def unregister_for_atexit(obj: _Releasable) -> None:
    """Take ``obj`` out of the atexit safety net."""
    with _atexit_lock:
        _live.discard(obj)


def _release_all_at_exit() -> None:
    """atexit safety net: release every override a live keeper or session still holds."""
    with _atexit_lock:
        objs = list(_live)
    for obj in objs:
        try:
            obj._safety_release()
        except BaseException:  # pragma: no cover - last line of defence (also a signal re-raised after it)
            log.exception("override release at exit failed or was interrupted after it")


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by the SIGTERM handler an active
    :class:`~selfosc_mav.link.override.OverrideSession` installs."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(f"terminated by signal {signal.Signals(signum).name}")
        self.signum = signum


def in_main_thread() -> bool:
    """Whether the caller runs in the main thread (the only one Python delivers signals to)."""
    return threading.current_thread() is threading.main_thread()


@contextmanager
def signals_deferred(redeliver: bool = False) -> Iterator[list[int]]:
    """Defer SIGINT/SIGTERM (main thread only) while a release is in progress; yields the deferred list.

    With ``redeliver`` the deferred signals are raised again once the previous handlers are back (so an outer
    deferral, or the normal handler, sees them after the release).
    """
    pending: list[int] = []
    if not in_main_thread():
        yield pending
        return

    def _defer(signum: int, frame: FrameType | None) -> None:
        log.warning("signal %s during RC override release: finishing the release first", signum)
        pending.append(signum)

    saved: dict[signal.Signals, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with suppress(ValueError, OSError):
            saved[sig] = signal.signal(sig, _defer)
    try:
        yield pending
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        if redeliver:
            for signum in dict.fromkeys(pending):
                signal.raise_signal(signum)
