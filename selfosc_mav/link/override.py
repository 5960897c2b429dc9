"""RC override handling: wire encoding, keep-alive, lock-step answering and guaranteed release.

Two pieces:

* :class:`OverrideKeeper` lives inside a link. It remembers which channels are held and with which PWM,
  resends them when no override went out for ``keepalive_s`` of wall time (ArduSub drops an override after
  ``RC_OVERRIDE_TIME``, default 3 s; the lock-step simulator waits for one per frame), and releases
  (neutral 1500, then 0 = back to the RC receiver) without ever raising. The owning link calls
  :meth:`OverrideKeeper.tick` from its timer thread. A process-wide ``atexit`` safety net releases whatever a
  live keeper still holds.
* :class:`OverrideSession` is what experiment code uses, over any :class:`~selfosc_mav.link.base.VehicleLink`::

      with OverrideSession(link, channels=[4]) as session:
          while running:
              sample = link.next_sample("yaw", timeout_s=1.0)
              session.answer(sample, {4: command_to_pwm(u)})   # exactly one override per sample
      # released here: normal end, exception, Ctrl-C (KeyboardInterrupt) or SIGTERM

  While the session is active in the main thread, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt
  subclass) in the main thread, so the ``with`` block unwinds and releases; the previous handler is restored
  on exit. During the release itself SIGINT/SIGTERM are deferred so a second signal cannot cut it short.

The lock-step rule (docs/contracts.md): while it holds an override the companion answers every sample of its
measurement message with exactly one RC_CHANNELS_OVERRIDE; a keep-alive goes out only after 0.5 s without one.
:meth:`OverrideSession.answer` enforces "at most one per sample"; the keeper's keep-alive covers the gaps.
"""

from __future__ import annotations

import atexit
import logging
import signal
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager, suppress
from types import FrameType, TracebackType
from typing import Any, Protocol

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.base import PWM_NEUTRAL_US, Sample, VehicleLink

log = logging.getLogger(__name__)

#: RC_CHANNELS_OVERRIDE has 18 channels in MAVLink 2.
RC_CHANNEL_COUNT = 18
#: Our API value meaning "release this channel to the RC receiver".
RELEASE = 0
#: Wire values (MAVLink spec): channels 1-8 ignore = UINT16_MAX, release = 0;
#: channels 9-18 ignore = 0, release = UINT16_MAX - 1.
WIRE_IGNORE_LOW = 65535
WIRE_RELEASE_LOW = 0
WIRE_IGNORE_HIGH = 0
WIRE_RELEASE_HIGH = 65534
#: Accepted PWM range for an override value [µs] (anything else is a programming error).
PWM_MIN_US = 800
PWM_MAX_US = 2200
#: Default keep-alive period [s of wall time]; well inside ArduSub's RC_OVERRIDE_TIME (3 s).
DEFAULT_KEEPALIVE_S = 0.5


def validate_override(channels: Mapping[int, int]) -> dict[int, int]:
    """Check 1-based channel numbers and PWM values; returns a plain dict copy.

    Raises
    ------
    ConfigError
        A channel outside 1..18 or a value that is neither 0 (release) nor 800..2200 µs.
    """
    out: dict[int, int] = {}
    for ch, pwm in channels.items():
        if not 1 <= int(ch) <= RC_CHANNEL_COUNT:
            raise ConfigError(f"RC channel {ch} out of range 1..{RC_CHANNEL_COUNT}")
        value = int(pwm)
        if value != RELEASE and not PWM_MIN_US <= value <= PWM_MAX_US:
            raise ConfigError(f"RC channel {ch}: PWM {pwm} µs outside {PWM_MIN_US}..{PWM_MAX_US} (0 = release)")
        out[int(ch)] = value
    return out


def encode_override(channels: Mapping[int, int]) -> list[int]:
    """The 18 wire values of RC_CHANNELS_OVERRIDE for ``{channel: pwm or 0 (release)}``; others ignored."""
    fields = [WIRE_IGNORE_LOW] * 8 + [WIRE_IGNORE_HIGH] * (RC_CHANNEL_COUNT - 8)
    for ch, pwm in channels.items():
        high = ch > 8
        if pwm == RELEASE:
            fields[ch - 1] = WIRE_RELEASE_HIGH if high else WIRE_RELEASE_LOW
        else:
            fields[ch - 1] = pwm
    return fields


class _Releasable(Protocol):
    def _safety_release(self) -> None: ...


_live: weakref.WeakSet[Any] = weakref.WeakSet()
_atexit_lock = threading.Lock()
_atexit_registered = False


def _register_for_atexit(obj: _Releasable) -> None:
    global _atexit_registered
    with _atexit_lock:
        _live.add(obj)
        if not _atexit_registered:
            atexit.register(_release_all_at_exit)
            _atexit_registered = True


def _unregister_for_atexit(obj: _Releasable) -> None:
    with _atexit_lock:
        _live.discard(obj)


def _release_all_at_exit() -> None:
    """atexit safety net: release every override a live keeper or session still holds."""
    with _atexit_lock:
        objs = list(_live)
    for obj in objs:
        try:
            obj._safety_release()
        except Exception:  # pragma: no cover - last line of defence, must not raise at exit
            log.exception("override release at exit failed")


class OverrideKeeper:
    """Held-channel state, keep-alive and release for one link.

    Parameters
    ----------
    send : callable
        Sends one RC_CHANNELS_OVERRIDE for ``{channel: pwm or 0}`` (the link's raw sender; may raise).
    keepalive_s : float
        Resend the held values when no override went out for this long [s, wall time].
    clock : callable
        Monotonic clock [s] (injectable for tests).
    """

    def __init__(
        self,
        send: Callable[[Mapping[int, int]], None],
        keepalive_s: float = DEFAULT_KEEPALIVE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if keepalive_s <= 0:
            raise ConfigError(f"keepalive_s must be > 0, got {keepalive_s}")
        self._send_raw = send
        self.keepalive_s = keepalive_s
        self._clock = clock
        self._lock = threading.RLock()
        self._held: dict[int, int] = {}
        self._last_sent = -float("inf")
        self.sent_count = 0
        self.keepalive_count = 0
        _register_for_atexit(self)

    @property
    def held(self) -> dict[int, int]:
        """Channels currently overridden, with the last PWM sent [µs]."""
        with self._lock:
            return dict(self._held)

    @property
    def last_sent_s(self) -> float:
        """Monotonic time of the last override sent (−inf if none)."""
        with self._lock:
            return self._last_sent

    def send(self, channels: Mapping[int, int]) -> None:
        """Send an override now and remember the held values (0 releases that channel). May raise."""
        values = validate_override(channels)
        if not values:
            return
        with self._lock:
            self._send_raw(values)
            self._last_sent = self._clock()
            self.sent_count += 1
            for ch, pwm in values.items():
                if pwm == RELEASE:
                    self._held.pop(ch, None)
                else:
                    self._held[ch] = pwm

    def tick(self) -> bool:
        """Send a keep-alive if channels are held and none went out for ``keepalive_s``; True if sent."""
        with self._lock:
            if not self._held or self._clock() - self._last_sent < self.keepalive_s:
                return False
            values = dict(self._held)
            try:
                self._send_raw(values)
            except Exception as exc:
                log.warning("RC override keep-alive failed: %s", exc)
                self._last_sent = self._clock()  # do not spin on a dead link
                return False
            self._last_sent = self._clock()
            self.keepalive_count += 1
            log.debug("RC override keep-alive %s", values)
            return True

    def release(self, channels: Iterable[int] | None = None) -> None:
        """Neutral (1500) then 0 on ``channels`` (default: all held). Never raises; logs failures."""
        with self._lock:
            chans = sorted(self._held) if channels is None else sorted({int(c) for c in channels})
            if not chans:
                return
            for ch in chans:
                self._held.pop(ch, None)
            for phase, value in (("neutral", PWM_NEUTRAL_US), ("release", RELEASE)):
                try:
                    self._send_raw({ch: value for ch in chans})
                    self._last_sent = self._clock()
                    self.sent_count += 1
                except Exception as exc:
                    log.error("RC override %s on channels %s failed: %s", phase, chans, exc)
            log.info("RC override released on channels %s", chans)

    def _safety_release(self) -> None:
        if self.held:
            log.warning("releasing RC override at interpreter exit: %s", self.held)
            self.release()

    def close(self) -> None:
        """Release everything held and leave the atexit registry."""
        self.release()
        _unregister_for_atexit(self)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by the SIGTERM handler an active :class:`OverrideSession` installs."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(f"terminated by signal {signal.Signals(signum).name}")
        self.signum = signum


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def _signals_deferred() -> Iterator[list[int]]:
    """Defer SIGINT/SIGTERM (main thread only) while a release is in progress; yields the deferred list."""
    pending: list[int] = []
    if not _in_main_thread():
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


class OverrideSession:
    """Hold RC override on some channels for the length of a ``with`` block; always release at the end.

    Parameters
    ----------
    link : VehicleLink
        Any link (MavlinkLink, FakeLink).
    channels : iterable of int
        The 1-based RC channels this session may override (e.g. ``[4]`` yaw, ``[3]`` heave).
    handle_sigterm : bool
        Install a SIGTERM handler raising :class:`Terminated` while active (main thread only).

    Notes
    -----
    Release = neutral 1500 on every held channel, then 0 — on normal exit, on any exception, on
    KeyboardInterrupt and on SIGTERM; also from :meth:`release` (idempotent) and from an atexit safety net.
    Release never raises (a dead link is logged). Exceptions from the block propagate unchanged.
    """

    def __init__(self, link: VehicleLink, channels: Iterable[int], *, handle_sigterm: bool = True) -> None:
        self.link = link
        self.channels: tuple[int, ...] = tuple(sorted({int(c) for c in channels}))
        validate_override({c: PWM_NEUTRAL_US for c in self.channels})
        if not self.channels:
            raise ConfigError("OverrideSession needs at least one channel")
        self.handle_sigterm = handle_sigterm
        self._active = False
        self._released = True
        self._prev_sigterm: Any = None
        self._sigterm_installed = False
        self._last_answered_s: float | None = None
        self.answered = 0

    # -- context manager -------------------------------------------------------------------------------
    def __enter__(self) -> OverrideSession:
        self._active = True
        self._released = False
        _register_for_atexit(self)
        if self.handle_sigterm and _in_main_thread():
            self._prev_sigterm = signal.signal(signal.SIGTERM, self._on_sigterm)
            self._sigterm_installed = True
        log.debug("override session on channels %s started", self.channels)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            if exc_type is not None:
                log.warning("override session ended by %s: releasing channels %s", exc_type.__name__, self.channels)
            self.release()
        finally:
            if self._sigterm_installed:
                signal.signal(signal.SIGTERM, self._prev_sigterm)
                self._sigterm_installed = False
            self._active = False
            _unregister_for_atexit(self)

    @staticmethod
    def _on_sigterm(signum: int, frame: FrameType | None) -> None:
        raise Terminated(signum)

    # -- sending ---------------------------------------------------------------------------------------
    def _check(self, values: Mapping[int, int]) -> dict[int, int]:
        out = validate_override(values)
        extra = set(out) - set(self.channels)
        if extra:
            raise ConfigError(f"channels {sorted(extra)} are not part of this session {list(self.channels)}")
        return out

    def send(self, values: Mapping[int, int]) -> None:
        """Send an override on (some of) this session's channels, outside the per-sample rule."""
        self.link.send_override(self._check(values))
        self._released = False

    def answer(self, sample: Sample, values: Mapping[int, int]) -> bool:
        """Lock-step answer: one override for ``sample``. Returns False (and sends nothing) if that sample
        (or a newer one) was already answered."""
        if self._last_answered_s is not None and sample.time_s <= self._last_answered_s:
            log.warning("sample at t=%.3f s already answered; not sending a second override", sample.time_s)
            return False
        self.send(values)
        self._last_answered_s = sample.time_s
        self.answered += 1
        return True

    def neutral(self) -> None:
        """Send neutral (1500 µs) on every channel of the session (still held)."""
        self.send({c: PWM_NEUTRAL_US for c in self.channels})

    def release(self) -> None:
        """Neutral then 0 on the session's channels. Idempotent, never raises."""
        if self._released:
            return
        self._released = True
        with _signals_deferred() as pending:
            try:
                self.link.release_override(self.channels)
            except Exception:  # release_override must not raise; be defensive anyway
                log.exception("release_override raised")
        if pending:
            log.warning("deferred signal(s) %s after release", pending)
            if signal.SIGTERM in pending and self._sigterm_installed:
                raise Terminated(signal.SIGTERM)
            if signal.SIGINT in pending:
                raise KeyboardInterrupt

    def _safety_release(self) -> None:
        if not self._released:
            log.warning("releasing RC override session %s at interpreter exit", self.channels)
            self.release()
