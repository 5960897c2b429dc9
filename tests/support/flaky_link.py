"""FakeLinks with the faults the tune's vehicle side must survive: lost parameter answers, a pilot's stick."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from selfosc_mav.axes import Axis
from selfosc_mav.errors import LinkTimeoutError, ParameterError, ParameterTimeoutError
from selfosc_mav.link.base import ChannelEcho, Sample
from selfosc_mav.link.params import ParamReads
from tests.support.fake_link import FakeLink


class FlakyLink(FakeLink):
    """A FakeLink that loses answers, as lost PARAM_VALUEs on a real link do.

    ``lost_reads[name]``: that many next reads of ``name`` get no answer. ``silent_after_write``: reads of
    these names get no answer once the name was written (a read-back that never comes back).
    ``lost_writes[name]``: that many next writes of ``name`` are applied but their echo is lost.
    ``list_fails``: ``read_all_params`` never completes (an incomplete list).
    ``stick``: (vehicle time [s], channel, PWM [µs]) from which RC_CHANNELS shows a pilot's stick.
    ``telemetry_gap_at``: once vehicle time reaches it, one ``next_sample`` times out (a telemetry outage
    that ends; the heartbeat stays).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.lost_reads: dict[str, int] = {}
        self.lost_writes: dict[str, int] = {}
        self.silent_after_write: set[str] = set()
        self.list_fails = False
        self.stick: tuple[float, int, int] | None = None
        self.telemetry_gap_at: float | None = None
        self.reads: list[str] = []

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        if self.telemetry_gap_at is not None and self.time_s >= self.telemetry_gap_at:
            self.telemetry_gap_at = None
            raise LinkTimeoutError(f"no sample for {axis} within {timeout_s:g} s")
        return super().next_sample(axis, timeout_s)

    def read_param(self, name: str, timeout_s: float = 3.0) -> float:
        self.reads.append(name)
        if self._answer_lost(name):
            raise ParameterTimeoutError(f"read {name}: no PARAM_VALUE within {timeout_s:g} s")
        return super().read_param(name, timeout_s)

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0) -> ParamReads:
        """The reads by name at once, each lost as :meth:`read_param` would lose it (then unanswered)."""
        wanted = list(dict.fromkeys(names))
        self.reads.extend(wanted)
        lost = [n for n in wanted if self._answer_lost(n)]
        reads = super().read_params([n for n in wanted if n not in lost], timeout_s)
        reads.unanswered = [n for n in wanted if n in lost or n in reads.unanswered]
        reads.requests = len(wanted)
        return reads

    def _answer_lost(self, name: str) -> bool:
        if self.lost_reads.get(name, 0) > 0:
            self.lost_reads[name] -= 1
            return True
        return name in self.silent_after_write and any(w.name == name for w in self.param_writes)

    def read_all_params(self, timeout_s: float = 30.0) -> dict[str, float]:
        if self.list_fails:
            raise ParameterError("parameter list incomplete: indices 3, 7 never arrived")
        return super().read_all_params(timeout_s)

    def write_param(self, name: str, value: float, retries: int = 3, timeout_s: float = 2.0) -> float:
        if self.lost_writes.get(name, 0) > 0:
            self.lost_writes[name] -= 1
            super().write_param(name, value, retries=0)  # applied, but its echo is lost
            raise ParameterTimeoutError(f"write of parameter {name}: no echo after {1 + retries} attempt(s)")
        return super().write_param(name, value, retries, timeout_s)

    def channel_echoes(self, channel: int) -> list[ChannelEcho]:
        echoes = super().channel_echoes(channel)
        if self.stick is None:
            return echoes
        at_s, stick_channel, pwm = self.stick
        if channel != stick_channel:
            return echoes
        return [ChannelEcho(e.time_s, pwm) if e.time_s >= at_s else e for e in echoes]
