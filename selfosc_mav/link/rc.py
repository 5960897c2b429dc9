"""RC override over MAVLink: RC_CHANNELS_OVERRIDE through the link's
:class:`~selfosc_mav.link.override_keeper.OverrideKeeper`, the RC_CHANNELS echoes of the channels, and the
monitor that lets a release confirm itself from those echoes.

RC_CHANNELS reports that are not newer than the last one are not recorded twice.
"""

from __future__ import annotations

import logging
import queue
import time
from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.base import ChannelEcho
from selfosc_mav.link.commands import CMD_SET_MESSAGE_INTERVAL
from selfosc_mav.link.connection import REBOOT_BACKSTEP_S, MavlinkConnection
from selfosc_mav.link.override import RC_CHANNEL_COUNT, encode_override
from selfosc_mav.link.override_keeper import OverrideKeeper, RcReport

log = logging.getLogger(__name__)

#: RC_CHANNELS counts as streaming for a release when this many arrived in the last second.
_RC_STREAMING_MIN = 3
#: Rate a release asks RC_CHANNELS at when it is not streaming [Hz].
_RELEASE_RC_RATE_HZ = 10.0


class _RcMonitor:
    """RC_CHANNELS reports for one confirmed release (see :class:`~selfosc_mav.link.override_keeper.ReleaseMonitor`)."""

    def __init__(self, rc: RcOverrideChannel, q: queue.Queue[Any], start_vehicle_time_s: float | None) -> None:
        self._rc = rc
        self._q = q
        self._start = start_vehicle_time_s

    def __enter__(self) -> _RcMonitor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def start_vehicle_time_s(self) -> float | None:
        return self._start

    @property
    def reports_streaming(self) -> bool:
        return self._rc.rc_streaming()

    def request_reports(self) -> None:
        self._rc.request_rc_channels()

    def reports(self, timeout_s: float) -> list[RcReport]:
        out: list[Any] = []
        try:
            out.append(self._q.get(timeout=max(0.0, timeout_s)) if timeout_s > 0 else self._q.get_nowait())
        except queue.Empty:
            return []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        return [
            RcReport(
                m.time_boot_ms / 1000.0,
                {ch: int(getattr(m, f"chan{ch}_raw", 0)) for ch in range(1, RC_CHANNEL_COUNT + 1)},
            )
            for m in out
        ]


class RcOverrideChannel:
    """The :class:`~selfosc_mav.link.base.OverrideChannel` role of a :class:`~selfosc_mav.link.mavlink.MavlinkLink`.

    ``keepalive_s`` and ``release_timeout_s`` go to its :class:`~selfosc_mav.link.override_keeper.OverrideKeeper`;
    ``echo_queue_max`` bounds each channel's echo list.
    """

    def __init__(
        self, transport: MavlinkConnection, *, keepalive_s: float, release_timeout_s: float, echo_queue_max: int
    ) -> None:
        self._transport = transport
        self._echo_max = echo_queue_max
        self._last_rc_time_s: float | None = None
        self._rc_arrivals: deque[float] = deque(maxlen=_RC_STREAMING_MIN)
        self._echoes: dict[int, deque[ChannelEcho]] = {}
        self.keeper = OverrideKeeper(
            self.send_raw,
            keepalive_s=keepalive_s,
            monitor=self._release_monitor,
            release_timeout_s=release_timeout_s,
        )
        transport.on_message("RC_CHANNELS", self._on_rc_channels)
        transport.on_tick(self.keeper.tick)

    def _on_rc_channels(self, msg: Any, now: float) -> bool:
        t_s = msg.time_boot_ms / 1000.0
        last = self._last_rc_time_s
        if last is not None and last - REBOOT_BACKSTEP_S <= t_s <= last:
            self._transport.duplicates_dropped += 1
            return False  # a duplicate or reordered report: recorded once, in order
        self._last_rc_time_s = t_s
        self._rc_arrivals.append(now)
        for ch, echoes in self._echoes.items():
            pwm = getattr(msg, f"chan{ch}_raw", None)
            if pwm is not None:  # chancount counts receiver channels only; overrides show anyway
                echoes.append(ChannelEcho(t_s, int(pwm)))
        return True

    def channel_echoes(self, channel: int) -> list[ChannelEcho]:
        """RC_CHANNELS reports of ``channel`` since the last call (see VehicleLink)."""
        if not 1 <= channel <= RC_CHANNEL_COUNT:
            raise ConfigError(f"RC channel must be 1..18, got {channel!r}")
        with self._transport.cond:
            echoes = self._echoes.setdefault(channel, deque(maxlen=self._echo_max))
            out = list(echoes)
            echoes.clear()
            return out

    def send_raw(self, channels: Mapping[int, int]) -> None:
        """One RC_CHANNELS_OVERRIDE for ``{channel: pwm or 0}`` (the keeper's raw sender; may raise)."""
        fields = encode_override(channels)
        sysid, compid = self._transport.target()
        self._transport.send(lambda mav: mav.rc_channels_override_send(sysid, compid, *fields))

    def send_override(self, channels: Mapping[int, int]) -> None:
        self._transport.identity  # noqa: B018 - raises LinkError if no vehicle
        self.keeper.send(channels)

    def release_override(self, channels: Iterable[int]) -> bool:
        """Neutral until RC_CHANNELS confirms it, then 0 (see :mod:`selfosc_mav.link.override`); True if
        confirmed. Never raises; bounded by ``release_timeout_s``."""
        chans = list(channels)
        if self._transport.vehicle is None or self._transport.closed:
            log.error(
                "release_override(%s): link %s not usable, nothing sent; the vehicle may still apply the last override",
                chans,
                self._transport.connection,
            )
            return False
        return self.keeper.release(chans)

    @contextmanager
    def _release_monitor(self, channels: Iterable[int]) -> Iterator[_RcMonitor]:
        with self._transport.subscribe({"RC_CHANNELS"}) as q:
            with self._transport.cond:
                start = self._transport.latest_vehicle_time_s
            yield _RcMonitor(self, q, start)

    def rc_streaming(self) -> bool:
        """Whether RC_CHANNELS counts as streaming (at least three arrived in the last second)."""
        with self._transport.cond:
            arrivals = list(self._rc_arrivals)
        return len(arrivals) >= _RC_STREAMING_MIN and time.monotonic() - arrivals[0] <= 1.0

    def request_rc_channels(self) -> None:
        """SET_MESSAGE_INTERVAL for RC_CHANNELS without waiting for the ACK (a release must not block)."""
        self._transport.command_long(
            CMD_SET_MESSAGE_INTERVAL, [mavlink2.MAVLINK_MSG_ID_RC_CHANNELS, 1e6 / _RELEASE_RC_RATE_HZ]
        )

    @property
    def held_overrides(self) -> dict[int, int]:
        """Channels this link currently overrides, with the last PWM [µs]."""
        return self.keeper.held

    def close(self) -> bool:
        """Release everything held (see :meth:`OverrideKeeper.close`)."""
        return self.keeper.close()
