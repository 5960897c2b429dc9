"""RC override as experiment code holds it: wire encoding, and the :class:`OverrideSession`.

* :class:`OverrideSession` is what experiment code uses, over any link with an
  :class:`~selfosc_mav.link.base.OverrideChannel`::

      with OverrideSession(link, channels=[4]) as session:
          while running:
              sample = link.next_sample("yaw", timeout_s=1.0)
              session.answer(sample, {4: command_to_pwm(u)})   # exactly one override per sample
      # released here: normal end, exception, Ctrl-C (KeyboardInterrupt) or SIGTERM

  While the session is active in the main thread, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt
  subclass) in the main thread, so the ``with`` block unwinds and releases; the previous handler is restored
  on exit. During the release itself SIGINT/SIGTERM are deferred so a second signal cannot cut it short
  (:mod:`selfosc_mav.link.override_safety`).
* Inside a link, :class:`~selfosc_mav.link.override_keeper.OverrideKeeper` keeps the held channels alive and
  releases them with confirmation (its module docstring says how).

The lock-step rule (docs/contracts.md): while it holds an override the companion answers every sample of its
measurement message with exactly one RC_CHANNELS_OVERRIDE; a keep-alive goes out only after 0.5 s without one.
:meth:`OverrideSession.answer` enforces "at most one per sample"; the keeper's keep-alive covers the gaps.
"""

from __future__ import annotations

import logging
import signal
from collections.abc import Iterable, Mapping
from types import FrameType, TracebackType
from typing import Any

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.base import PWM_NEUTRAL_US, OverrideChannel, Sample
from selfosc_mav.link.override_safety import (
    Terminated,
    in_main_thread,
    register_for_atexit,
    signals_deferred,
    unregister_for_atexit,
)

__all__ = ["RELEASE", "OverrideSession", "Terminated", "encode_override", "validate_override"]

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


class OverrideSession:
    """Hold RC override on some channels for the length of a ``with`` block; always release at the end.

    Parameters
    ----------
    link : OverrideChannel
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

    def __init__(self, link: OverrideChannel, channels: Iterable[int], *, handle_sigterm: bool = True) -> None:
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
        register_for_atexit(self)
        if self.handle_sigterm and in_main_thread():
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
            unregister_for_atexit(self)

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
        with signals_deferred() as pending:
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
