"""RC override keep-alive and confirmed release: the :class:`OverrideKeeper` inside a link.

The keeper remembers which channels are held and with which PWM, resends them when no override went out for
``keepalive_s`` of wall time (ArduSub drops an override after ``RC_OVERRIDE_TIME``, default 3 s; the lock-step
simulator waits for one per frame), and releases them without ever raising. The owning link calls
:meth:`OverrideKeeper.tick` from its timer thread. A process-wide ``atexit`` safety net
(:mod:`selfosc_mav.link.override_safety`) releases whatever a live keeper still holds.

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
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import AbstractContextManager, suppress
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.base import PWM_NEUTRAL_US
from selfosc_mav.link.override import RELEASE, validate_override
from selfosc_mav.link.override_safety import register_for_atexit, signals_deferred, unregister_for_atexit

log = logging.getLogger(__name__)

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
        register_for_atexit(self)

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
        with signals_deferred(redeliver=True):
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
        unregister_for_atexit(self)
        return confirmed
