"""RC override handling: wire encoding, keep-alive, lock-step answering and guaranteed release.

Two pieces:

* :class:`OverrideKeeper` lives inside a link. It remembers which channels are held and with which PWM,
  resends them when no override went out for ``keepalive_s`` of wall time (ArduSub drops an override after
  ``RC_OVERRIDE_TIME``, default 3 s; the lock-step simulator waits for one per frame), and releases them
  without ever raising. The owning link calls :meth:`OverrideKeeper.tick` from its timer thread. A
  process-wide ``atexit`` safety net releases whatever a live keeper still holds.

Confirmed release
-----------------
An ArduSub that has never seen an RC receiver **latches the last override value** when an override expires
or is released (reference §3.2, RC_Channel::update), so a lost "neutral" datagram leaves the vehicle applying
the last relay command for ever. The release therefore (1) sends neutral (1500 µs) on the released channels
every ``resend_s`` until the vehicle's own RC_CHANNELS reports show neutral on every one of them, in
``confirm_reports`` consecutive reports stamped (vehicle time) after the release began — asking for
RC_CHANNELS if it is not streaming — and then (2) sends 0 (release to the receiver) ``zero_count`` times: with
neutral latched, a lost 0 is harmless. All of it is bounded by ``release_timeout_s``; if the echo never
confirmed neutral the release returns False and logs an error saying that the vehicle may still apply the
last override. A report showing a value we never sent on that channel (neither neutral nor any of our held
values) counts as released too: somebody else — the pilot's joystick or ground station — has the channel, and
what must not happen is our own last value staying latched; resending neutral then would fight the pilot.
SIGINT/SIGTERM arriving during a release are deferred to its end (main thread only), and the keeper's lock is
not held while waiting, so the link's timer thread (GCS heartbeat, keep-alive of other channels) keeps running.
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
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager, contextmanager, suppress
from dataclasses import dataclass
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
#: Default bound of a confirmed release [s of wall time]. With 20 % loss each way and 150 ms latency a
#: neutral reaches the vehicle and a neutral RC_CHANNELS report comes back within about a second nearly always.
DEFAULT_RELEASE_TIMEOUT_S = 4.0
#: Neutral is re-sent this often while the release waits for the echo [s]; also paces a lock-step simulator.
DEFAULT_RELEASE_RESEND_S = 0.05
#: Consecutive neutral RC_CHANNELS reports (after the release began) that confirm it.
DEFAULT_CONFIRM_REPORTS = 2
#: How many times 0 (release to the RC receiver) is sent once neutral is confirmed.
DEFAULT_ZERO_COUNT = 3
#: Spacing of those 0s [s], so that one burst of loss does not take them all.
_ZERO_SPACING_S = 0.02


@dataclass(frozen=True)
class RcReport:
    """One RC_CHANNELS report as a release sees it: vehicle time [s] and PWM [µs] per channel (1-based)."""

    time_s: float
    pwm_us: Mapping[int, int]


class ReleaseMonitor(Protocol):
    """What a confirmed release needs from its link, for the length of one release (a context manager)."""

    def __enter__(self) -> ReleaseMonitor: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...

    @property
    def start_vehicle_time_s(self) -> float | None:
        """The newest vehicle time the link had seen when the release began (None: none yet)."""
        ...

    def reports(self, timeout_s: float) -> list[RcReport]:
        """RC_CHANNELS reports received since the last call, waiting up to ``timeout_s`` for the first one."""
        ...

    def request_reports(self) -> None:
        """Ask the vehicle for RC_CHANNELS (fire and forget; called while reports are missing or slow)."""
        ...

    @property
    def reports_streaming(self) -> bool:
        """Whether RC_CHANNELS has been arriving often enough that no request is needed."""
        ...


def _off_our_values(pwm: int | None, ours: set[int]) -> bool:
    """Whether a reported channel value shows that none of our overrides is applied any more: neutral, or a value
    we never sent (someone else's input). Any value of ours may be a latched one (reordered datagrams can land an
    older value last); a channel missing from the report proves nothing."""
    return pwm is not None and (pwm == PWM_NEUTRAL_US or (pwm != 0 and pwm not in ours))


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
        except BaseException:  # pragma: no cover - last line of defence (also a signal re-raised after it)
            log.exception("override release at exit failed or was interrupted after it")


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
    monitor : callable, optional
        ``monitor(channels)`` opens a :class:`ReleaseMonitor` for a confirmed release. Without one a release
        can only send neutral and 0 and hope (it returns False: not confirmed).
    release_timeout_s : float
        Bound of one release [s, wall time] (confirmation wait; the final 0s come after it).
    resend_s, confirm_reports, zero_count :
        Neutral resend period [s], consecutive neutral reports needed, number of final 0s.
    sleep : callable
        ``sleep(seconds)`` used between the final 0s (injectable for tests).
    """

    def __init__(
        self,
        send: Callable[[Mapping[int, int]], None],
        keepalive_s: float = DEFAULT_KEEPALIVE_S,
        clock: Callable[[], float] = time.monotonic,
        *,
        monitor: Callable[[Sequence[int]], AbstractContextManager[ReleaseMonitor]] | None = None,
        release_timeout_s: float = DEFAULT_RELEASE_TIMEOUT_S,
        resend_s: float = DEFAULT_RELEASE_RESEND_S,
        confirm_reports: int = DEFAULT_CONFIRM_REPORTS,
        zero_count: int = DEFAULT_ZERO_COUNT,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not keepalive_s > 0:
            raise ConfigError(f"keepalive_s must be > 0, got {keepalive_s}")
        if not release_timeout_s >= 0:
            raise ConfigError(f"release_timeout_s must be >= 0, got {release_timeout_s}")
        if not resend_s > 0:
            raise ConfigError(f"release resend_s must be > 0, got {resend_s}")
        if confirm_reports < 1 or zero_count < 1:
            raise ConfigError(f"confirm_reports and zero_count must be >= 1, got {confirm_reports}, {zero_count}")
        self._send_raw = send
        self.keepalive_s = keepalive_s
        self._clock = clock
        self._sleep = sleep
        self._monitor = monitor
        self.release_timeout_s = release_timeout_s
        self.resend_s = resend_s
        self.confirm_reports = confirm_reports
        self.zero_count = zero_count
        self._lock = threading.RLock()
        self._held: dict[int, int] = {}
        self._ours: dict[int, set[int]] = {}  # every value held on a channel since its last release
        self._last_sent = -float("inf")
        self.sent_count = 0
        self.keepalive_count = 0
        self.last_release_confirmed: bool | None = None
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
                    self._ours.setdefault(ch, set()).add(pwm)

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

    def _send_logged(self, values: Mapping[int, int], phase: str) -> bool:
        try:
            with self._lock:
                self._send_raw(values)
                self._last_sent = self._clock()
                self.sent_count += 1
            return True
        except Exception as exc:
            log.warning("RC override %s %s failed: %s", phase, dict(values), exc)
            return False

    def release(self, channels: Iterable[int] | None = None) -> bool:
        """Release ``channels`` (default: all held): neutral until the echo confirms it, then 0.

        Returns True when the vehicle's RC_CHANNELS showed neutral on every channel after the release began,
        False otherwise (no monitor, no echo within ``release_timeout_s``, dead link). Never raises; logs an
        error when not confirmed. SIGINT/SIGTERM during the release are deferred to its end (main thread).
        """
        with self._lock:
            chans = sorted(self._held) if channels is None else sorted({int(c) for c in channels})
            if not chans:
                return True
            ours = {ch: self._ours.pop(ch, set()) - {PWM_NEUTRAL_US} for ch in chans}
            for ch in chans:
                self._held.pop(ch, None)  # the keep-alive stops resending the relay value at once
        with _signals_deferred(redeliver=True):
            try:
                confirmed = self._release_confirmed(chans, ours)
            except Exception:  # never raises: a bug here must not leave the override without its 0s
                log.exception("RC override release of channels %s failed", chans)
                confirmed = False
            zeros = 0
            for k in range(self.zero_count):
                if k:
                    self._sleep(_ZERO_SPACING_S)
                zeros += self._send_logged({ch: RELEASE for ch in chans}, "release (0)")
        self.last_release_confirmed = confirmed
        if confirmed:
            log.info("RC override released on channels %s (neutral confirmed by RC_CHANNELS, then 0)", chans)
        else:
            log.error(
                "RC override release on channels %s NOT confirmed within %.1f s: no RC_CHANNELS report showed "
                "neutral (%d of %d release messages sent). The vehicle may still apply the last override: an "
                "ArduSub without an RC receiver keeps the last value. Check the vehicle now (RC_CHANNELS in a "
                "ground station), send neutral on channel(s) %s or disarm it.",
                chans,
                self.release_timeout_s,
                zeros,
                self.zero_count,
                ", ".join(str(c) for c in chans),
            )
        return confirmed

    def _release_confirmed(self, chans: list[int], ours: Mapping[int, set[int]]) -> bool:
        """Neutral until ``confirm_reports`` fresh reports show every channel off our values (see module doc)."""
        neutral = {ch: PWM_NEUTRAL_US for ch in chans}
        deadline = self._clock() + self.release_timeout_s
        if self._monitor is None:
            self._send_logged(neutral, "neutral")
            return False
        with self._monitor(chans) as mon:
            last_t = mon.start_vehicle_time_s
            streak = 0
            next_send = self._clock()
            next_request = self._clock() if not mon.reports_streaming else self._clock() + 0.5
            while True:
                now = self._clock()
                if now >= deadline:
                    return False
                if now >= next_send:
                    self._send_logged(neutral, "neutral")
                    next_send = now + self.resend_s
                if now >= next_request and not mon.reports_streaming:
                    with suppress(Exception):
                        mon.request_reports()
                    next_request = now + 0.5
                wait = max(0.0, min(next_send, deadline) - self._clock())
                for rep in mon.reports(wait):
                    if last_t is not None and rep.time_s <= last_t:
                        continue  # from before the release began, a duplicate, or reordered: proves nothing
                    last_t = rep.time_s
                    if all(_off_our_values(rep.pwm_us.get(ch), ours.get(ch, set())) for ch in chans):
                        streak += 1
                        if streak >= self.confirm_reports:
                            return True
                    else:
                        streak = 0

    def _safety_release(self) -> None:
        if self.held:
            log.warning("releasing RC override at interpreter exit: %s", self.held)
            self.release()

    def close(self) -> bool:
        """Release everything held and leave the atexit registry; returns :meth:`release`'s outcome."""
        confirmed = self.release()
        _unregister_for_atexit(self)
        return confirmed


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by the SIGTERM handler an active :class:`OverrideSession` installs."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(f"terminated by signal {signal.Signals(signum).name}")
        self.signum = signum


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def _signals_deferred(redeliver: bool = False) -> Iterator[list[int]]:
    """Defer SIGINT/SIGTERM (main thread only) while a release is in progress; yields the deferred list.

    With ``redeliver`` the deferred signals are raised again once the previous handlers are back (so an outer
    deferral, or the normal handler, sees them after the release).
    """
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
        if redeliver:
            for signum in dict.fromkeys(pending):
                signal.raise_signal(signum)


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
    Release = neutral 1500 on every held channel until the vehicle's RC_CHANNELS echo confirms it, then 0 (see
    the module docstring) — on normal exit, on any exception, on KeyboardInterrupt and on SIGTERM; also from
    :meth:`release` (idempotent) and from an atexit safety net. Release never raises (a dead link is logged);
    its outcome is :attr:`release_confirmed`. Exceptions from the block propagate unchanged.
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
        self.release_confirmed: bool | None = None
        """Outcome of the release: None before it, then True (echo confirmed neutral) or False."""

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

    def release(self) -> bool | None:
        """Confirmed release of the session's channels (neutral until echoed, then 0). Idempotent, never
        raises (but re-raises a SIGINT/SIGTERM deferred during it); returns :attr:`release_confirmed`."""
        if self._released:
            return self.release_confirmed
        self._released = True
        with _signals_deferred() as pending:
            try:
                self.release_confirmed = bool(self.link.release_override(self.channels))
            except Exception:  # release_override must not raise; be defensive anyway
                log.exception("release_override raised")
                self.release_confirmed = False
        if pending:
            log.warning("deferred signal(s) %s after release", pending)
            if signal.SIGTERM in pending and self._sigterm_installed:
                raise Terminated(signal.SIGTERM)
            if signal.SIGINT in pending:
                raise KeyboardInterrupt
        return self.release_confirmed

    def _safety_release(self) -> None:
        if not self._released:
            log.warning("releasing RC override session %s at interpreter exit", self.channels)
            self.release()
