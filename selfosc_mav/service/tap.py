"""The held link as one run sees it: the page's Stop checked at every sample, and every sample and override
seen on the way (for the live plot and the status).

:class:`RunLink` hands every call to the held :class:`~selfosc_mav.link.base.VehicleLink` unchanged, except
that :meth:`RunLink.next_sample` (and the rate measurement of the pre-check) first raises
:class:`StopRequested` when a stop was asked for. StopRequested is a KeyboardInterrupt, so a stop takes exactly
the path Ctrl-C takes in ``tune-yaw`` / ``tune-depth``: the relay experiment releases the override (confirmed
by the echo), puts the mode back and keeps its record (:mod:`selfosc_mav.experiment.relay_run`); in the
verification step the transaction notes it and, with ``revert_on_fail``, puts the backup back
(:mod:`selfosc_mav.transaction`). It is raised once per stop request, so the cleanup paths, which read samples
and write parameters themselves, run undisturbed. Parameter writes are not interrupted: a stop during them
takes effect at the next sample (the verification step), as Ctrl-C would leave the writes' own rollback alone.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from typing import Any

from selfosc_mav.axes import Axis
from selfosc_mav.link.base import Sample, VehicleLink

__all__ = ["RunLink", "StopRequested"]


class StopRequested(KeyboardInterrupt):
    """The page's Stop (``POST /api/runs/current/stop``): a Ctrl-C from the web page."""


class RunLink:
    """A :class:`VehicleLink` for one run: ``link`` with the stop check and the sample tap.

    Parameters
    ----------
    link : VehicleLink
        The link the service holds.
    on_sample : callable
        Called with the axis and each sample as :meth:`next_sample` returns it (on the run's thread).
    on_override : callable
        Called with each override sent (channel → PWM [µs]).
    """

    def __init__(self, link: VehicleLink, on_sample: Callable[[Axis, Sample], None],
                 on_override: Callable[[Mapping[int, int]], None]) -> None:
        self._link = link
        self._on_sample = on_sample
        self._on_override = on_override
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.stop_requested = False
        """Whether a stop was asked for during this run (stays True)."""

    def request_stop(self) -> None:
        """Ask the run to stop at its next sample (any thread)."""
        with self._lock:
            self.stop_requested = True
            self._stop.set()

    def _check_stop(self) -> None:
        if self._stop.is_set():
            with self._lock:
                if not self._stop.is_set():
                    return
                self._stop.clear()  # once per request: the Ctrl-C cleanup reads samples itself
            raise StopRequested("stopped from the web page")

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        self._check_stop()
        sample = self._link.next_sample(axis, timeout_s)
        self._on_sample(axis, sample)
        return sample

    def measure_rate(self, message: str, duration_s: float) -> float:
        self._check_stop()
        return self._link.measure_rate(message, duration_s)

    def send_override(self, channels: Mapping[int, int]) -> None:
        self._link.send_override(channels)
        self._on_override(channels)

    def __getattr__(self, name: str) -> Any:
        # every other role of the link (status, commands, parameters, release, echoes) passes through unchanged
        return getattr(self._link, name)
