"""Telemetry: stream rates (asked for and measured) and the per-axis sample queues.

Each axis is measured from its :attr:`~selfosc_mav.axes.AxisSpec.measurement_message`. Duplicated or
reordered telemetry is delivered once, in vehicle-time order.
"""

from __future__ import annotations

import bisect
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.axes import Axis, spec
from selfosc_mav.errors import CommandRejectedError, ConfigError, LinkTimeoutError
from selfosc_mav.link.base import Sample
from selfosc_mav.link.commands import CMD_SET_MESSAGE_INTERVAL, RESULT_ACCEPTED, VehicleCommander, result_name
from selfosc_mav.link.connection import REBOOT_BACKSTEP_S, MavlinkConnection
from selfosc_mav.link.wire import get_before, message_id

log = logging.getLogger(__name__)

#: REQUEST_DATA_STREAM group carrying a message in ArduPilot (reference §5.3), for the fallback.
DATA_STREAM_OF: dict[str, int] = {
    "ATTITUDE": mavlink2.MAV_DATA_STREAM_EXTRA1,
    "AHRS2": mavlink2.MAV_DATA_STREAM_EXTRA1,
    "VFR_HUD": mavlink2.MAV_DATA_STREAM_EXTRA2,
    "GLOBAL_POSITION_INT": mavlink2.MAV_DATA_STREAM_POSITION,
    "LOCAL_POSITION_NED": mavlink2.MAV_DATA_STREAM_POSITION,
    "RAW_IMU": mavlink2.MAV_DATA_STREAM_RAW_SENSORS,
    "SCALED_PRESSURE": mavlink2.MAV_DATA_STREAM_RAW_SENSORS,
    "SCALED_PRESSURE2": mavlink2.MAV_DATA_STREAM_RAW_SENSORS,
    "SYS_STATUS": mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS,
    "RC_CHANNELS": mavlink2.MAV_DATA_STREAM_RC_CHANNELS,
    "SERVO_OUTPUT_RAW": mavlink2.MAV_DATA_STREAM_RC_CHANNELS,
}

#: How each measurement message reads as (value, rate): ATTITUDE heading [rad] and yaw rate [rad/s];
#: GLOBAL_POSITION_INT height [m] and vertical speed [m/s], both up positive (= −depth, −vz).
_VALUE_AND_RATE: dict[str, Callable[[Any], tuple[float, float]]] = {
    "ATTITUDE": lambda m: (float(m.yaw), float(m.yawspeed)),
    "GLOBAL_POSITION_INT": lambda m: (m.relative_alt / 1000.0, -m.vz / 100.0),
}


def _vehicle_time_s(msg: Any) -> float | None:
    """A message's vehicle time [s] from ``time_boot_ms`` or ``time_usec`` (None if it has neither)."""
    t_ms = getattr(msg, "time_boot_ms", None)
    if t_ms is not None:
        return float(t_ms) / 1000.0
    t_us = getattr(msg, "time_usec", None)
    if t_us is not None:
        return float(t_us) / 1e6
    return None


class TelemetryStreams:
    """The :class:`~selfosc_mav.link.base.TelemetrySource` role of a :class:`~selfosc_mav.link.mavlink.MavlinkLink`.

    ``sample_queue_max`` bounds each axis' sample queue (oldest dropped, with a warning, beyond it).
    """

    def __init__(self, transport: MavlinkConnection, commands: VehicleCommander, sample_queue_max: int) -> None:
        self._transport = transport
        self._commands = commands
        self._queues: dict[Axis, deque[Sample]] = {axis: deque() for axis in Axis}
        self._collecting: dict[Axis, bool] = {axis: False for axis in Axis}
        self._last_returned: dict[Axis, float | None] = {axis: None for axis in Axis}
        self._queue_max = sample_queue_max
        self._overflowed: dict[Axis, int] = {axis: 0 for axis in Axis}
        for axis in Axis:
            transport.on_message(spec(axis).measurement_message, self._sample_handler(axis))

    def _sample_handler(self, axis: Axis) -> Callable[[Any, float], bool]:
        value_and_rate = _VALUE_AND_RATE[spec(axis).measurement_message]
        wrap = spec(axis).wrap

        def handle(msg: Any, now: float) -> bool:
            value, rate = value_and_rate(msg)
            self._queue_sample(axis, Sample(msg.time_boot_ms / 1000.0, wrap(value), rate))
            return True

        return handle

    def _queue_sample(self, axis: Axis, sample: Sample) -> None:
        if not self._collecting[axis]:
            return
        q = self._queues[axis]
        last = self._last_returned[axis]
        if last is not None and last - REBOOT_BACKSTEP_S <= sample.time_s <= last:
            self._transport.duplicates_dropped += 1
            return  # not newer than what was delivered: a duplicate or a late (reordered) datagram
        if q and sample.time_s <= q[-1].time_s and q[-1].time_s - sample.time_s < REBOOT_BACKSTEP_S:
            # reordered (or duplicated) while queued: keep vehicle-time order, once per time stamp
            times = [s.time_s for s in q]
            i = bisect.bisect_left(times, sample.time_s)
            if i < len(times) and times[i] == sample.time_s:
                self._transport.duplicates_dropped += 1
                return
            q.insert(i, sample)
            return
        if len(q) >= self._queue_max:
            q.popleft()
            self._overflowed[axis] += 1
            if self._overflowed[axis] in (1, 10, 100, 1000) or self._overflowed[axis] % 10000 == 0:
                log.warning(
                    "%s sample queue full (%d): dropped %d oldest", axis, self._queue_max, self._overflowed[axis]
                )
        q.append(sample)

    def request_rate(self, message: str, rate_hz: float, timeout_s: float = 3.0) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (re-sent every 0.5 s until answered or ``timeout_s``); if refused or
        unanswered, REQUEST_DATA_STREAM for its stream group.

        ``rate_hz`` ≤ 0 stops the message. Raises CommandRejectedError if the interval command was refused
        and the message belongs to no known data stream. Whether the rate arrives is for
        :meth:`measure_rate` to say (REQUEST_DATA_STREAM has no answer).
        """
        mid = message_id(message)
        if not math.isfinite(rate_hz):
            raise ConfigError(f"request_rate {message}: rate must be finite, got {rate_hz!r}")
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        result = self._commands.command_until_ack(CMD_SET_MESSAGE_INTERVAL, [mid, interval_us], timeout_s=timeout_s)
        if result == RESULT_ACCEPTED:
            log.info("%s requested at %g Hz (SET_MESSAGE_INTERVAL)", message, rate_hz)
            return
        how = "unanswered" if result is None else result_name(result)
        stream = DATA_STREAM_OF.get(message.upper())
        if stream is None:
            text = (
                f"SET_MESSAGE_INTERVAL for {message} at {rate_hz:g} Hz {how}"
                + (f" within {timeout_s:g} s on {self._transport.connection}" if result is None else "")
                + f", and no REQUEST_DATA_STREAM group is known for {message}"
            )
            raise LinkTimeoutError(text) if result is None else CommandRejectedError(text)
        sysid, compid = self._transport.target()
        rate = max(1, round(rate_hz)) if rate_hz > 0 else 0
        start = 1 if rate_hz > 0 else 0
        for _ in range(3):  # no answer exists: send it a few times so one lost datagram does not matter
            self._transport.send(lambda mav: mav.request_data_stream_send(sysid, compid, stream, rate, start))
        log.warning(
            "SET_MESSAGE_INTERVAL for %s %s; fell back to REQUEST_DATA_STREAM stream %d at %d Hz",
            message,
            how,
            stream,
            rate,
        )

    def measure_rate(self, message: str, duration_s: float, wall_timeout_s: float | None = None) -> float:
        """The rate the vehicle sends ``message`` at [Hz], over ``duration_s`` of vehicle time
        (time_boot_ms/time_usec; host time if the message has neither) or until ``wall_timeout_s`` (default
        2·duration + 2 s) passes. Returns 0.0 if fewer than two arrived.

        The rate is one over the median spacing of the vehicle timestamps that arrived: datagrams lost at
        random (up to about half of them) leave most spacings at one send interval, so a lossy link does not
        read as a slow vehicle, while a stream the vehicle or a router really slowed down does. The arrival
        rate and the share lost are logged beside it.
        """
        name = message.upper()
        message_id(name)
        wall = 2.0 * duration_s + 2.0 if wall_timeout_s is None else wall_timeout_s
        deadline = time.monotonic() + wall
        stamps: list[float] = []
        with self._transport.subscribe({name}) as q:
            while (msg := get_before(q, deadline)) is not None:
                t = _vehicle_time_s(msg)
                if t is not None and stamps and stamps[-1] - REBOOT_BACKSTEP_S <= t <= stamps[-1]:
                    continue  # duplicated or reordered datagram: one message, counted once
                stamps.append(time.monotonic() if t is None else t)
                if stamps[-1] - stamps[0] >= duration_s:
                    break
        if len(stamps) < 2 or stamps[-1] <= stamps[0]:
            log.warning("%s: %d arrivals in %.1f s of wall time", name, len(stamps), wall)
            return 0.0
        arrivals = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        spacing = float(np.median(np.diff(stamps)))
        rate = 1.0 / spacing if spacing > 0.0 else arrivals
        lost = max(0.0, 1.0 - arrivals / rate)
        log.info(
            "%s sent at %.1f Hz (median spacing in vehicle time), %.1f Hz arrive (%.0f%% lost; %d messages)",
            name,
            rate,
            arrivals,
            100.0 * lost,
            len(stamps),
        )
        return rate

    # ---------------------------------------------------------------- samples
    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        """Oldest queued sample of ``axis`` newer than the last one returned (see VehicleLink)."""
        if axis not in self._queues:
            raise ConfigError(f"unknown axis {axis!r} (yaw or heave)")
        deadline = time.monotonic() + timeout_s
        with self._transport.cond:
            self._collecting[axis] = True
            q = self._queues[axis]
            while True:
                while q:
                    sample = q.popleft()
                    last = self._last_returned[axis]
                    if last is not None and sample.time_s <= last:
                        if sample.time_s < last - REBOOT_BACKSTEP_S:
                            log.warning(
                                "%s: vehicle time went back from %.3f to %.3f s (reboot?)", axis, last, sample.time_s
                            )
                        else:
                            continue
                    self._last_returned[axis] = sample.time_s
                    return sample
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LinkTimeoutError(
                        f"no {spec(axis).measurement_message} sample for {axis} within {timeout_s:g} s on "
                        f"{self._transport.connection}"
                    )
                self._transport.cond.wait(remaining)

    def flush_samples(self, axis: Axis) -> int:
        """Drop the queued samples of ``axis`` and start queueing it; returns how many were dropped."""
        with self._transport.cond:
            self._collecting[axis] = True
            n = len(self._queues[axis])
            self._queues[axis].clear()
            return n
