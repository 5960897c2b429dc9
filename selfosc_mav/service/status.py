"""The vehicle link the service holds: connected once, watched, reconnected after a loss or a reboot, and the
status the page shows.

:class:`LinkHolder` runs one watch thread. It connects through the link factory (for ``serve``:
:func:`selfosc_mav.cli_common.connect`, the CLI's own connection, whose GCS heartbeat keeps running while the
link is open); checks the vehicle's heartbeat every :data:`POLL_S`; and when the heartbeat has been gone for
the link's own timeout (``status()`` raises) or the vehicle time went back (a reboot), closes the link and
connects again, counting ``reconnects`` — never while a run or a restore is using the link (they see the loss
themselves and end by their own safe paths; the reconnect follows). After each connect, and after each run,
it reads the dialect and the current gains once (:meth:`LinkHolder.refresh_gains`).

The heading, depth and telemetry rates come from a subscription to the vehicle's messages when the link has
one (:class:`~selfosc_mav.link.mavlink.MavlinkLink`), closed while a run holds the link (at hundreds of messages
a second it would compete with the run's lock-step loop for the receive thread and the interpreter); during a
run, and on any link, they come from the samples the run reads (the :class:`~selfosc_mav.service.tap.RunLink`
tap feeds :meth:`LinkHolder.note_sample`). A rate is measured as the companion's rate pre-check measures it
(:meth:`~selfosc_mav.link.telemetry.TelemetryStreams.measure_rate`): one over the median spacing of the vehicle
timestamps, so it is the vehicle's rate also under the simulator's ``--speedup`` (where messages arrive that
many times faster on the host's clock) and random datagram loss does not lower it (:class:`StampRate`).
"""

from __future__ import annotations

import itertools
import logging
import math
import queue
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from selfosc_mav.axes import Axis, spec
from selfosc_mav.design.dialects import ARDUSUB_ALIASES, ipd_parameter_names
from selfosc_mav.errors import LinkError, ParameterTimeoutError, SelfOscError
from selfosc_mav.link.base import Sample, VehicleLink
from selfosc_mav.transaction import resolve_dialect

__all__ = ["LinkFactory", "LinkHolder", "StampRate", "gain_names"]

log = logging.getLogger(__name__)

LinkFactory = Callable[[], VehicleLink]

#: How often the watch thread looks at the vehicle's heartbeat [s].
POLL_S = 0.5
#: Wait between two failed connection attempts [s].
RECONNECT_WAIT_S = 2.0
#: The rates are of the messages that arrived in this window [s of host time]: a stream that stops reads 0 after it.
RATE_WINDOW_S = 2.0
#: Most arrivals a rate keeps (2 s of a 200 Hz stream at the simulator's --speedup 10): bounds its memory.
RATE_MAX_ARRIVALS = 4096
#: The messages whose rates the status shows (the measurement messages, the echo, the heartbeat).
WATCHED = ("ATTITUDE", "GLOBAL_POSITION_INT", "RC_CHANNELS", "HEARTBEAT")
#: Vehicle time this far behind the newest seen [s] is a reboot (the link's own rule, link/connection.py).
REBOOT_BACKSTEP_S = 5.0
#: Bound of the dialect probe and of the gains read of the status [s] (the page waits for neither).
GAINS_TIMEOUT_S = 5.0
#: How long a run or a restore waits for the gains read to end [s] (three reads of GAINS_TIMEOUT_S at most).
USE_WAIT_S = 4 * GAINS_TIMEOUT_S

_ARDUSUB_YAW = ["ATC_ANG_YAW_P", "ATC_RAT_YAW_P", "ATC_RAT_YAW_I", "ATC_RAT_YAW_D", "ATC_RAT_YAW_IMAX"]
_ARDUSUB_DEPTH = ["depth_pos_p", "depth_vel_p", "depth_acc_p", "depth_acc_i", "depth_acc_d", "depth_acc_imax"]


class StampRate:
    """The rate a message is sent at, from the vehicle timestamps of its arrivals in the last
    :data:`RATE_WINDOW_S` of host time: one over their median spacing [Hz] (the rate pre-check's rule,
    ``TelemetryStreams.measure_rate``). A duplicated or reordered datagram (a stamp not newer than the last) is
    counted once; a stamp :data:`REBOOT_BACKSTEP_S` behind the last (a reboot) starts the count again. A message
    without a vehicle timestamp (HEARTBEAT) is stamped by the caller with its receive time, else its host arrival
    time: its rate is the wall-clock one."""

    def __init__(self) -> None:
        self._arrivals: deque[tuple[float, float]] = deque(maxlen=RATE_MAX_ARRIVALS)  # (host s, vehicle s)

    def add(self, host_s: float, vehicle_s: float | None) -> None:
        """One arrival at host time ``host_s`` [s] stamped ``vehicle_s`` [s] by the vehicle (None: unstamped)."""
        stamp = host_s if vehicle_s is None else vehicle_s
        if self._arrivals:
            last = self._arrivals[-1][1]
            if stamp < last - REBOOT_BACKSTEP_S:
                self._arrivals.clear()
            elif stamp <= last:
                return
        self._arrivals.append((host_s, stamp))

    def rate_hz(self, now_s: float) -> float:
        """The rate [Hz] at host time ``now_s``; 0.0 with fewer than two arrivals in the window."""
        while self._arrivals and self._arrivals[0][0] < now_s - RATE_WINDOW_S:
            self._arrivals.popleft()
        if len(self._arrivals) < 2:
            return 0.0
        stamps = [stamp for _, stamp in self._arrivals]
        spacing = statistics.median(b - a for a, b in itertools.pairwise(stamps))
        return 1.0 / spacing if spacing > 0.0 else 0.0


def _vehicle_time_s(msg: Any) -> float | None:
    """A message's vehicle time [s] from ``time_boot_ms`` or ``time_usec`` (None if it has neither; the link's
    own rule, link/telemetry.py)."""
    t_ms = getattr(msg, "time_boot_ms", None)
    if t_ms is not None:
        return float(t_ms) / 1000.0
    t_us = getattr(msg, "time_usec", None)
    return float(t_us) / 1e6 if t_us is not None else None


def gain_names(dialect: str) -> list[str]:
    """The heading and depth gains the status shows for a parameter dialect (both axes)."""
    if dialect == "ipd":
        return ipd_parameter_names(Axis.YAW) + ipd_parameter_names(Axis.HEAVE)
    era = 0 if dialect == "ardusub-4.7" else 1  # ARDUSUB_ALIASES: (4.7 master name, 4.6 name)
    return _ARDUSUB_YAW + [ARDUSUB_ALIASES[key][era] for key in _ARDUSUB_DEPTH]


class LinkHolder:
    """The one vehicle link of the service, kept connected (see the module docstring).

    Parameters
    ----------
    factory : callable
        Opens a link and waits for the vehicle (raises LinkError/LinkTimeoutError when none answers).
    url : str
        The connection string, for the status.
    gains : bool
        Whether to read the dialect and gains after connecting (tests of the API turn it off for speed).
    """

    def __init__(self, factory: LinkFactory, url: str, *, gains: bool = True) -> None:
        self._factory = factory
        self.url = url
        self._read_gains = gains
        self._lock = threading.Lock()
        self._use = threading.Lock()
        """Held by whoever drives the vehicle or its parameters: a run, a restore, the gains read."""
        self._link: VehicleLink | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._gains_thread: threading.Thread | None = None
        self.reconnects = 0
        self.last_error: str | None = None
        self._lost = False
        self._heartbeat_age: float | None = None
        self._armed: bool | None = None
        self._mode: int | None = None
        self._heading_deg: float | None = None
        self._depth_m: float | None = None
        self._rates: dict[str, StampRate] = {}
        self._newest_vehicle_s: float | None = None
        self._rebooted = False
        self.dialect: str | None = None
        self.gains: dict[str, float] = {}
        self._gains_wanted = True
        self.user: str | None = None
        """Who holds the link now: "run", "restore", "gains" or None."""

    # -- lifecycle -----------------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the watch thread (connects in the background)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, name="selfosc-link-watch", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop watching and close the link (its close releases any override left held)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._lock:
            link, self._link = self._link, None
        if link is not None:
            link.close()
        if self._gains_thread is not None:  # its reads end with the link
            self._gains_thread.join(timeout=2.0)

    # -- use by a run or a restore ---------------------------------------------------------------------------

    @property
    def link(self) -> VehicleLink | None:
        """The link if the vehicle is there now (heartbeat fresh), else None."""
        with self._lock:
            return None if self._lost else self._link

    @contextmanager
    def using(self, purpose: str, timeout_s: float = USE_WAIT_S) -> Iterator[VehicleLink]:
        """The link, held for ``purpose`` ("run", "restore") of driving the vehicle or its parameters (no
        reconnect, no gains read meanwhile); waits for a gains read to end.

        Raises LinkError when the vehicle is not there, TimeoutError when the link stays busy.
        """
        if not self._use.acquire(timeout=timeout_s):
            raise TimeoutError(f"the vehicle link is busy ({self.user or 'reading the gains'})")
        self.user = purpose
        try:
            link = self.link
            if link is None:
                raise LinkError(f"no vehicle on {self.url}: {self.last_error or 'no heartbeat'}")
            yield link
        finally:
            self.user = None
            self._use.release()
            self._gains_wanted = True

    # -- what a run's samples tell -----------------------------------------------------------------------------

    def note_sample(self, axis: Axis, sample: Sample) -> None:
        """A sample a run read: the heading or depth of the status, and the rate of its message (any link, also
        one without subscriptions; during a run the status's subscription is closed)."""
        with self._lock:
            self._rates.setdefault(spec(axis).measurement_message, StampRate()).add(time.monotonic(), sample.time_s)
            if axis == Axis.YAW:
                self._heading_deg = math.degrees(sample.value) % 360.0
            else:
                self._depth_m = -sample.value

    # -- the status ----------------------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The ``link`` and ``vehicle`` parts of ``GET /api/status`` (None where unknown)."""
        now = time.monotonic()
        with self._lock:
            connected = self._link is not None and not self._lost
            rates = {m: round(self._rates[m].rate_hz(now), 1) for m in WATCHED if m in self._rates}
            return {
                "link": {"url": self.url, "connected": connected, "last_heartbeat_age_s": self._heartbeat_age,
                         "reconnects": self.reconnects, "error": None if connected else self.last_error},
                "vehicle": {"armed": self._armed if connected else None, "mode": self._mode if connected else None,
                            "heading_deg": self._heading_deg, "depth_m": self._depth_m, "telemetry_hz": rates,
                            "dialect": self.dialect, "gains": dict(self.gains)},
            }  # fmt: skip

    # -- the watch thread ------------------------------------------------------------------------------------

    def _watch(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                link = self._link
            if link is None:
                if not self._connect():
                    self._stop.wait(RECONNECT_WAIT_S)
                continue
            try:
                if self.user == "run":  # no subscription while a run streams: nothing to slow its loop down
                    with self._lock:  # from now on the run's samples give the rate of its message, and the
                        self._rates = {}  # other messages are not seen: no stale "0 Hz" of them
                    self._watch_link(link, None)
                else:
                    with self._subscription(link) as messages:
                        self._watch_link(link, messages)
            except Exception:  # the watch must not die: log, reconnect
                log.exception("link watch of %s failed; reconnecting", self.url)
                self._drop_link()

    def _connect(self) -> bool:
        try:
            link = self._factory()
        except (SelfOscError, OSError) as exc:
            with self._lock:
                self.last_error = f"cannot connect to {self.url}: {exc}"
            log.warning("%s", self.last_error)
            return False
        if self._stop.is_set():  # the service closed while the vehicle was being found
            link.close()
            return False
        with self._lock:
            self._link, self._lost, self.last_error = link, True, None
            self._newest_vehicle_s, self._rebooted = None, False
            self._rates = {}
        self._gains_wanted = True
        self._poll(link)  # the status has the heartbeat's state as soon as it says "connected"
        log.info("connected to system %d via %s", link.identity.system_id, self.url)
        return True

    def _watch_link(self, link: VehicleLink, messages: queue.Queue[Any] | None) -> None:
        """Watch ``link`` until it is dropped, or a run starts or ends (the subscription changes then)."""
        next_poll = 0.0
        for_run = self.user == "run"
        while not self._stop.is_set() and (self.user == "run") == for_run:
            if messages is not None:
                self._drain(messages, timeout_s=0.1)
            else:
                self._stop.wait(0.1)
            now = time.monotonic()
            if now < next_poll:
                continue
            next_poll = now + POLL_S
            self._poll(link)
            with self._lock:
                gone = self._lost or self._rebooted
            if gone and self._use.acquire(blocking=False):
                try:  # idle: a fresh link (a run or a restore holding it ends on its own first)
                    why = "vehicle rebooted" if self._rebooted else "heartbeat lost"
                    log.warning("%s on %s: reconnecting", why, self.url)
                    self._drop_link(why)
                    with self._lock:
                        self.reconnects += 1
                finally:
                    self._use.release()
                return
            if self._gains_wanted and not gone and self._read_gains and self._use.acquire(blocking=False):
                self.user = "gains"
                self._gains_wanted = False
                self._gains_thread = threading.Thread(target=self._gains_then_release, args=(link,),
                                                      name="selfosc-status-gains", daemon=True)
                self._gains_thread.start()

    def _gains_then_release(self, link: VehicleLink) -> None:
        """The gains read, in a thread of its own: each probe may wait GAINS_TIMEOUT_S, and meanwhile the watch
        keeps polling the heartbeat and taking the messages (it stalled 3-5 s after each connect on the
        simulator, the status frozen and its rates at 0). Holds the link's use (no run, restore, reconnect)."""
        try:
            self.refresh_gains(link)
        except Exception:  # a link closed under the read (shutdown): the status keeps its gains unknown
            log.exception("gains read of the status failed")
        finally:
            self.user = None
            self._use.release()

    def _poll(self, link: VehicleLink) -> None:
        try:
            status = link.status()
        except LinkError as exc:
            with self._lock:
                if not self._lost:
                    log.warning("vehicle heartbeat lost on %s: %s", self.url, exc)
                self._lost, self.last_error, self._heartbeat_age = True, str(exc), None
            return
        with self._lock:
            self._lost = False
            self._armed, self._mode, self._heartbeat_age = status.armed, status.custom_mode, status.heartbeat_age_s

    def _drop_link(self, why: str | None = None) -> None:
        with self._lock:
            link, self._link = self._link, None
            if why is not None:
                self.last_error = why
        if link is not None:
            try:
                link.close()
            except Exception as exc:  # a dead socket: nothing more to release
                log.warning("closing the link to %s: %s", self.url, exc)

    @contextmanager
    def _subscription(self, link: VehicleLink) -> Iterator[queue.Queue[Any] | None]:
        transport = getattr(link, "transport", None)
        subscribe = getattr(transport, "subscribe", None)
        if subscribe is None:  # a link without message subscriptions (the test fake): samples of runs only
            yield None
            return
        with subscribe(WATCHED) as messages:
            yield messages

    def _drain(self, messages: queue.Queue[Any], timeout_s: float) -> None:
        try:
            msg = messages.get(timeout=timeout_s)
        except queue.Empty:
            return
        while True:
            self._take(msg)
            try:
                msg = messages.get_nowait()
            except queue.Empty:
                return

    def _take(self, msg: Any) -> None:
        mtype = msg.get_type()
        now = time.monotonic()
        with self._lock:
            t = _vehicle_time_s(msg)
            stamp = t if t is not None else self._unstamped_time(msg)
            self._rates.setdefault(mtype, StampRate()).add(now, stamp)
            if t is not None:
                if self._newest_vehicle_s is not None and t < self._newest_vehicle_s - REBOOT_BACKSTEP_S:
                    self._rebooted = True
                self._newest_vehicle_s = t if self._newest_vehicle_s is None else max(t, self._newest_vehicle_s)
            if mtype == "ATTITUDE":
                self._heading_deg = math.degrees(float(msg.yaw)) % 360.0
            elif mtype == "GLOBAL_POSITION_INT":
                self._depth_m = -float(msg.relative_alt) / 1000.0

    def _unstamped_time(self, msg: Any) -> float | None:
        """The time of a message without a vehicle stamp (HEARTBEAT) [s]: the newest vehicle time seen (the
        stamped messages arrive in the same stream, so under the simulator's --speedup its rate is the vehicle's,
        within one spacing of the stamped stream), else its receive time (pymavlink's ``_timestamp``) — never when
        this thread drained it, where a backlog would read as a burst."""
        if self._newest_vehicle_s is not None:
            return self._newest_vehicle_s
        received = getattr(msg, "_timestamp", None)
        return float(received) if isinstance(received, int | float) else None

    def refresh_gains(self, link: VehicleLink) -> None:
        """Read the parameter dialect and the gains of both axes (logged, never raised: the status shows None)."""
        try:
            dialect = resolve_dialect(link, "auto", GAINS_TIMEOUT_S)
            reads = link.read_params(gain_names(dialect), timeout_s=GAINS_TIMEOUT_S)
        except (SelfOscError, ParameterTimeoutError) as exc:
            log.info("gains of the status not read: %s", exc)
            return
        with self._lock:
            self.dialect, self.gains = dialect, dict(reads.values)
