"""The vehicle's 18 RC inputs as the flight code reads them: override values, calibration, expiry.

What arrives over MAVLink is applied by :mod:`sim.endpoint.rc_input`; this module keeps the channel values and
answers "what does channel n read now" (§4.1 of the reference) and "is the stick centred".
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from sim.endpoint.state import VehicleState

log = logging.getLogger("sim.endpoint")

#: Calibration (min, trim, max, dead zone) [µs] of a channel without RCn_* parameters.
_UNCALIBRATED = (1100.0, 1500.0, 1900.0, 0.0)

#: Stick positions the control code reads: (yaw stick, throttle stick, yaw centred, throttle centred).
Sticks = tuple[float, float, bool, bool]


@dataclass
class _Channel:
    value: int = 0  # active override PWM, 0 = none
    t_us: int = 0
    wall: float = 0.0
    latched: int = 0  # value kept after expiry in "latch" mode


class RcChannels:
    """Channels 1–18 (index 0 unused) with their overrides, calibration and axis map."""

    def __init__(self, state: VehicleState) -> None:
        self.state = state
        self.channels = [_Channel() for _ in range(19)]  # 1-based
        self._any_override = False
        self._sticks: Sticks | None = None
        self.rcmap: dict[str, int] = {}
        self.rc_cal: list[tuple[float, float, float, float]] = []
        self.yaw_scale = 1.0

    def configure(self) -> None:
        """RCMAP_*, RCn_MIN/TRIM/MAX/DZ and ACRO_YAW_P, from the parameters."""
        p = self.state.params
        self.rcmap = {
            axis: p.get_int(f"RCMAP_{axis}") for axis in ("PITCH", "ROLL", "THROTTLE", "YAW", "FORWARD", "LATERAL")
        }
        self.rc_cal = [_UNCALIBRATED] + [
            (p[f"RC{ch}_MIN"], p[f"RC{ch}_TRIM"], p[f"RC{ch}_MAX"], p[f"RC{ch}_DZ"]) if ch <= 8 else _UNCALIBRATED
            for ch in range(1, 19)
        ]
        self.yaw_scale = p["ACRO_YAW_P"] / 3.375
        self._sticks = None

    def value(self, ch: int) -> int:
        """PWM [µs] channel ``ch`` reads now (1500 on 1–8 and 0 on 9–18 without override or latched value)."""
        c = self.channels[ch]
        if c.value:
            return c.value
        if c.latched:
            return c.latched
        return 1500 if ch <= 8 else 0

    def norm(self, ch: int) -> float:
        """ArduPilot norm_input (§4.1): ±1 around trim, no dead zone."""
        pwm = self.value(ch)
        if pwm == 0:
            return 0.0
        lo, trim, hi, _ = self.rc_cal[ch]
        if pwm > trim:
            v = (pwm - trim) / (hi - trim) if hi > trim else 0.0
        else:
            v = (pwm - trim) / (trim - lo) if trim > lo else 0.0
        return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)

    def _stick_centred(self, ch: int) -> bool:
        _, trim, _, dz = self.rc_cal[ch]
        return abs(self.value(ch) - trim) <= dz

    def _throttle_centred(self) -> bool:
        ch = self.rcmap["THROTTLE"]
        lo, _trim, hi, dz = self.rc_cal[ch]
        pwm = self.value(ch)
        span = hi - (lo + dz)
        if span <= 0:
            return True
        control_in = 1000.0 * (pwm - (lo + dz)) / span
        mid = 1000.0 * (1500 - (lo + dz)) / span
        return abs(control_in - mid) <= self.state.params["THR_DZ"]

    def sticks(self) -> Sticks:
        """Yaw stick (scaled by ACRO_YAW_P, ±1), throttle stick (±1) and whether each is centred; computed once
        per change of the channels or of the parameters."""
        sticks = self._sticks
        if sticks is None:
            yaw_ch = self.rcmap["YAW"]
            sticks = self._sticks = (
                max(-1.0, min(1.0, self.norm(yaw_ch) * self.yaw_scale)),
                self.norm(self.rcmap["THROTTLE"]),
                self._stick_centred(yaw_ch),
                self._throttle_centred(),
            )
        return sticks

    def override_active(self) -> bool:
        return any(c.value for c in self.channels)

    def set_override(self, ch: int, value: int, wall: float) -> None:
        c = self.channels[ch]
        c.value = value
        c.latched = 0
        c.t_us = self.state.t_us
        c.wall = wall
        self._sticks = None
        self._any_override = True

    def release(self, ch: int) -> None:
        """Release to the RC receiver. ArduSub without one keeps the last value (RC_Channel::update returns
        before touching radio_in), which ``--override-expiry latch`` reproduces; ``neutral`` reads 1500."""
        c = self.channels[ch]
        if self.state.opt.override_expiry == "latch":
            c.latched = c.value or c.latched
        else:
            c.latched = 0
        c.value = 0
        self._sticks = None

    def expire(self) -> None:
        """50 Hz: expire overrides (both vehicle and wall time past RC_OVERRIDE_TIME)."""
        timeout = self.state.params["RC_OVERRIDE_TIME"]
        if timeout <= 0.0 or not self._any_override:
            return
        limit_us = int(timeout * 1e6)
        wall = time.monotonic()
        self._any_override = False
        t_us = self.state.t_us
        for ch in range(1, 19):
            c = self.channels[ch]
            if c.value:
                self._any_override = True
            if c.value and t_us - c.t_us > limit_us and wall - c.wall > timeout:
                self.state.stats.add("override_expired")
                log.info("RC override on channel %d expired", ch)
                c.latched = c.value if self.state.opt.override_expiry == "latch" else 0
                c.value = 0
                self._sticks = None
