"""A FakeLink behind a router that resets the stream rates (MAVProxy's ``--streamrate 4``), in vehicle time."""

from __future__ import annotations

from typing import Any

from selfosc_mav.axes import Axis
from selfosc_mav.link.base import Sample
from tests.support.fake_link import FakeLink

#: MAVProxy's default --streamrate [Hz] (traces README "Companion through MAVProxy as a router").
ROUTER_HZ = 4.0


class RouterFake(FakeLink):
    """A FakeLink behind a router that resets every stream to 4 Hz once at ``reset_at_s`` (vehicle time), as
    REQUEST_DATA_STREAM(ALL) does on the firmware; with ``fight`` it resets again after each of our requests."""

    def __init__(self, reset_at_s: float, fight: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.reset_at_s: float | None = reset_at_s
        self.fight = fight
        self.resets = 0

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        if self.reset_at_s is not None and self.time_s >= self.reset_at_s:
            self.reset_at_s = None
            self._reset()
        return super().next_sample(axis, timeout_s)

    def _reset(self) -> None:
        for message in ("ATTITUDE", "GLOBAL_POSITION_INT", "RC_CHANNELS"):
            self._rates[message] = ROUTER_HZ
        self.resets += 1

    def request_rate(self, message: str, rate_hz: float) -> None:
        super().request_rate(message, rate_hz)
        if self.fight and self.resets:
            self._reset()
