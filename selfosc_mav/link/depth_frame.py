"""The offset between the depth we measure and the depth ArduSub's ALT_HOLD controller holds.

We measure GLOBAL_POSITION_INT.relative_alt, which is relative to *home*. ArduSub in ALT_HOLD takes the
``alt`` of SET_POSITION_TARGET_GLOBAL_INT as a Z target relative to the *EKF origin*, whatever the frame field
says (ArduSub GCS_Mavlink.cpp, ``handle_message`` of SET_POSITION_TARGET_GLOBAL_INT:
``pos_control.set_pos_desired_U_cm(packet.alt*100)`` in ALT_HOLD). Home and origin are set from the baro at
different moments, so the two frames differ by a constant that changes from boot to boot: in the firmware
traces (../shared/ardusub-sitl-traces/README.md, "Depth measurements") relative_alt + LOCAL_POSITION_NED.z =
−0.049 ± 0.001 m, and a relative_alt target settled 5–16 cm off.

LOCAL_POSITION_NED.z is the position below the EKF origin [m], the controller's own frame, so

    offset = relative_alt + LOCAL_POSITION_NED.z          (both at the same vehicle time)
    origin-up target = home-up target − offset            (relative_alt = −z + offset)

The target is converted rather than the measurement moved to LOCAL_POSITION_NED: the offset is constant on a
boot, so the conversion is exact, and everything else (relay experiments, identification, the envelope, the
verification's response) keeps measuring the one relative_alt stream it always did. Without LOCAL_POSITION_NED
(a vehicle that does not send it) there is no offset and the target is sent as before.
"""

from __future__ import annotations

import bisect
import logging
import statistics
import threading
from collections import deque
from typing import Any

log = logging.getLogger(__name__)

#: GLOBAL_POSITION_INT samples kept to pair with a LOCAL_POSITION_NED [s of vehicle time].
HISTORY_S = 2.0
#: Largest gap between the two GLOBAL_POSITION_INT samples a LOCAL_POSITION_NED time is interpolated in [s]
#: (at 1 m/s a 0.25 s gap interpolated linearly is still exact for a constant speed).
MAX_PAIR_GAP_S = 0.25
#: Offsets kept; their median is the answer (one late or reordered datagram cannot move it) [count].
OFFSETS_KEPT = 21
#: An offset older than this, in vehicle time, behind the newest GLOBAL_POSITION_INT is stale [s]
#: (LOCAL_POSITION_NED stopped: the vehicle or a router changed the streams; home may have moved since).
STALE_S = 5.0


class DepthFrame:
    """The home-vs-origin offset [m] from GLOBAL_POSITION_INT and LOCAL_POSITION_NED pairs.

    Fed with :meth:`add` (any message; other types are ignored), thread-safe. :meth:`offset_m` is None until a
    pair was seen, and again when LOCAL_POSITION_NED stopped for :data:`STALE_S` or the vehicle rebooted.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._gpi: deque[tuple[float, float]] = deque()  # (vehicle time [s], relative_alt [m] up positive)
        self._offsets: deque[tuple[float, float]] = deque(maxlen=OFFSETS_KEPT)  # (vehicle time [s], offset [m])
        self._pending: deque[tuple[float, float]] = deque(maxlen=8)  # LOCAL_POSITION_NED not yet bracketed

    def add(self, msg: Any) -> None:
        """One GLOBAL_POSITION_INT or LOCAL_POSITION_NED of the vehicle."""
        mtype = msg.get_type()
        with self._lock:
            if mtype == "GLOBAL_POSITION_INT":
                self._add_height(float(msg.time_boot_ms) / 1000.0, float(msg.relative_alt) / 1000.0)
            elif mtype == "LOCAL_POSITION_NED":
                self._pending.append((float(msg.time_boot_ms) / 1000.0, float(msg.z)))
                self._pair_pending()

    def _add_height(self, t: float, height: float) -> None:
        if self._gpi and t < self._gpi[-1][0] - 1.0:  # vehicle time went back: a reboot, new home and origin
            self._gpi.clear()
            self._offsets.clear()
            self._pending.clear()
        if self._gpi and t <= self._gpi[-1][0]:
            return  # duplicate or reordered: the history stays in time order
        self._gpi.append((t, height))
        while self._gpi and self._gpi[0][0] < t - HISTORY_S:
            self._gpi.popleft()
        self._pair_pending()

    def _pair_pending(self) -> None:
        keep: deque[tuple[float, float]] = deque(maxlen=self._pending.maxlen)
        for t, z in self._pending:
            height = self._height_at(t)
            if height is None:
                if self._gpi and t > self._gpi[-1][0]:
                    keep.append((t, z))  # the GLOBAL_POSITION_INT after it has not arrived yet
                continue
            self._offsets.append((t, height + z))
        self._pending = keep

    def _height_at(self, t: float) -> float | None:
        """relative_alt [m] at vehicle time ``t``: a sample at ``t`` or linear between its neighbours."""
        times = [s[0] for s in self._gpi]
        i = bisect.bisect_left(times, t)
        if i < len(times) and times[i] == t:
            return self._gpi[i][1]
        if i == 0 or i == len(times):
            return None
        (t0, h0), (t1, h1) = self._gpi[i - 1], self._gpi[i]
        if t1 - t0 > MAX_PAIR_GAP_S:
            return None
        return h0 + (h1 - h0) * (t - t0) / (t1 - t0)

    def offset_m(self) -> float | None:
        """relative_alt + LOCAL_POSITION_NED.z [m] (median of the recent pairs), or None if not known now."""
        with self._lock:
            if not self._offsets:
                return None
            newest = self._gpi[-1][0] if self._gpi else self._offsets[-1][0]
            fresh = [o for t, o in self._offsets if t >= newest - STALE_S]
            return statistics.median(fresh) if fresh else None


def origin_alt(height_m: float, offset_m: float | None) -> float:
    """The SET_POSITION_TARGET_GLOBAL_INT ``alt`` [m, up, EKF origin] that makes relative_alt ``height_m``.

    ``offset_m`` = relative_alt + LOCAL_POSITION_NED.z; None (unknown) sends ``height_m`` unchanged.
    """
    return height_m if offset_m is None else height_m - offset_m
