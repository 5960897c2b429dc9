"""The parameter protocol over MAVLink: PARAM_REQUEST_READ by name (one or several at once), the full list
(PARAM_REQUEST_LIST, missing indices re-requested), PARAM_SET verified by its PARAM_VALUE echo, and the cache
of every PARAM_VALUE seen.

Parameter reads and writes are re-sent until answered, and "no answer"
(:class:`~selfosc_mav.errors.ParameterTimeoutError`) is never reported as "no such parameter"
(:class:`~selfosc_mav.errors.ParameterMissingError`: PARAM_ERROR, or a complete parameter list without the
name; see :mod:`selfosc_mav.link.params`).
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.errors import ConfigError, ParameterError, ParameterMissingError, ParameterTimeoutError
from selfosc_mav.link.connection import MavlinkConnection
from selfosc_mav.link.heartbeat import VehicleHeartbeat
from selfosc_mav.link.params import (
    PARAM_ERROR_DOES_NOT_EXIST,
    PARAM_TYPE_REAL32,
    ParameterListIncompleteError,
    ParamReads,
    float32,
    is_integer_type,
    values_match,
)
from selfosc_mav.link.wire import get_before

log = logging.getLogger(__name__)


def _param_error_name(code: int) -> str:
    entry = mavlink2.enums.get("MAV_PARAM_ERROR", {}).get(int(code))
    return str(entry.name) if entry is not None else f"MAV_PARAM_ERROR({code})"


class ParameterProtocol:
    """The :class:`~selfosc_mav.link.base.ParameterAccess` role of a :class:`~selfosc_mav.link.mavlink.MavlinkLink`."""

    def __init__(self, transport: MavlinkConnection, heartbeat: VehicleHeartbeat) -> None:
        self._transport = transport
        self._heartbeat = heartbeat
        self._param_cache: dict[str, tuple[float, int]] = {}
        transport.on_message("PARAM_VALUE", self._on_param_value)

    def _on_param_value(self, msg: Any, now: float) -> bool:
        self._param_cache[str(msg.param_id)] = (float(msg.param_value), int(msg.param_type))
        return True

    def cached_params(self) -> dict[str, float]:
        """Every parameter value seen in any PARAM_VALUE so far."""
        with self._transport.cond:
            return {k: v for k, (v, _) in self._param_cache.items()}

    def _param_error_for_us(self, m: Any) -> bool:
        target = int(getattr(m, "target_system", 0))
        comp = int(getattr(m, "target_component", 0))
        return target in (0, self._transport.source_system) and comp in (0, self._transport.source_component)

    def read_param(self, name: str, timeout_s: float = 5.0, resend_s: float = 0.4) -> float:
        """PARAM_REQUEST_READ by name, re-sent every ``resend_s``, until its PARAM_VALUE arrives.

        Raises
        ------
        ParameterMissingError
            The vehicle answered PARAM_ERROR DOES_NOT_EXIST (ArduPilot 4.7; GCS_Param.cpp param_io_timer).
        ParameterError
            Another PARAM_ERROR.
        ParameterTimeoutError
            No answer within ``timeout_s``. ArduSub ≤ 4.6 ignores unknown names, so this is never proof that
            the parameter is missing (:func:`selfosc_mav.link.params.param_presence` decides that).
        """
        reads = self.read_params([name], timeout_s=timeout_s, resend_s=resend_s)
        if name in reads.values:
            return reads.values[name]
        if name in reads.errors:
            code = reads.errors[name]
            if code == PARAM_ERROR_DOES_NOT_EXIST:
                raise ParameterMissingError(
                    f"vehicle has no parameter {name} (it answered PARAM_ERROR {_param_error_name(code)})"
                )
            raise ParameterError(f"reading {name}: vehicle answered PARAM_ERROR {_param_error_name(code)}")
        hb = "" if self._heartbeat.fresh() else "; no HEARTBEAT either: the link may be lost"
        raise ParameterTimeoutError(
            f"reading {name}: no answer to {reads.requests} PARAM_REQUEST_READ within {timeout_s:g} s on "
            f"{self._transport.connection} (the vehicle may still have it: ArduSub <= 4.6 does not answer unknown "
            f"names){hb}"
        )

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0, resend_s: float = 0.4) -> ParamReads:
        """Read several parameters by name at once: every unanswered name re-requested every ``resend_s``
        until answered (PARAM_VALUE or PARAM_ERROR) or ``timeout_s``. Never raises for one name; see
        :class:`~selfosc_mav.link.params.ParamReads`."""
        wanted = list(dict.fromkeys(names))
        for n in wanted:
            if not n or len(n) > 16:
                raise ConfigError(f"parameter name {n!r} is not 1..16 characters")
        sysid, compid = self._transport.target()
        out = ParamReads()
        deadline = time.monotonic() + timeout_s
        pending = set(wanted)

        def match(m: Any) -> bool:
            if str(m.param_id) not in pending:
                return False
            return m.get_type() == "PARAM_VALUE" or self._param_error_for_us(m)

        with self._transport.subscribe({"PARAM_VALUE", "PARAM_ERROR"}, match) as q:
            next_send = time.monotonic()
            while pending:
                now = time.monotonic()
                if now >= deadline:
                    break
                if now >= next_send:
                    # ArduPilot queues 20 requests: a batch of at most 10 per round leaves room for others
                    for n in [x for x in wanted if x in pending][:10]:
                        self._request_param_name(sysid, compid, n)
                        out.requests += 1
                    next_send = now + resend_s
                msg = get_before(q, min(deadline, next_send))
                if msg is None:
                    continue
                n = str(msg.param_id)
                if n not in pending:
                    continue  # a duplicate of an answer already taken
                pending.discard(n)
                if msg.get_type() == "PARAM_ERROR":
                    out.errors[n] = int(msg.error)
                else:
                    out.values[n] = float(msg.param_value)
        out.unanswered = [n for n in wanted if n in pending]
        return out

    def read_all_params(
        self, timeout_s: float = 60.0, idle_s: float = 0.5, batch: int = 20, attempts_per_index: int = 20
    ) -> dict[str, float]:
        """PARAM_REQUEST_LIST, collected by index; missing indices re-requested by index until the deadline.

        When nothing arrived for ``idle_s``, up to ``batch`` missing indices are requested again with
        PARAM_REQUEST_READ(index); each index at most ``attempts_per_index`` times (so a vehicle that never
        sends one index ends the read early instead of at the deadline).

        Raises
        ------
        ParameterTimeoutError
            Not a single PARAM_VALUE arrived.
        ParameterListIncompleteError
            Some indices never arrived (a ParameterTimeoutError; the message says which, ``.received`` holds
            what did arrive).
        """
        sysid, compid = self._transport.target()
        deadline = time.monotonic() + timeout_s
        by_index: dict[int, tuple[str, float]] = {}
        tries: dict[int, int] = {}
        count: int | None = None
        with self._transport.subscribe({"PARAM_VALUE"}) as q:
            self._transport.send(lambda mav: mav.param_request_list_send(sysid, compid))
            list_requests = 1
            last_rx = time.monotonic()
            while True:
                if count is not None and len(by_index) >= count:
                    break
                now = time.monotonic()
                if now >= deadline:
                    break
                try:
                    msg = q.get(timeout=max(0.005, min(0.1, deadline - now)))
                except queue.Empty:
                    if time.monotonic() - last_rx < idle_s:
                        continue
                    if count is None:
                        if list_requests < 10:
                            self._transport.send(lambda mav: mav.param_request_list_send(sysid, compid))
                            list_requests += 1
                        last_rx = time.monotonic()
                        continue
                    missing = [i for i in range(count) if i not in by_index and tries.get(i, 0) < attempts_per_index]
                    if not missing:
                        break
                    for i in missing[:batch]:
                        tries[i] = tries.get(i, 0) + 1
                        self._request_param_index(sysid, compid, i)
                    log.info("parameter list: re-requesting %d missing indices", min(batch, len(missing)))
                    last_rx = time.monotonic()
                    continue
                last_rx = time.monotonic()
                idx, n = int(msg.param_index), int(msg.param_count)
                if 0 <= idx < n:
                    if count is not None and n != count:
                        log.warning("parameter count changed from %d to %d during the list", count, n)
                    count = n
                    by_index[idx] = (str(msg.param_id), float(msg.param_value))
        if count is None:
            raise ParameterTimeoutError(
                f"no PARAM_VALUE within {timeout_s:g} s on {self._transport.connection} "
                f"({list_requests} PARAM_REQUEST_LIST)"
            )
        received = {name: value for name, value in by_index.values()}
        lost = sorted(set(range(count)) - set(by_index))
        if lost:
            shown = ", ".join(str(i) for i in lost[:20]) + (" ..." if len(lost) > 20 else "")
            raise ParameterListIncompleteError(
                f"parameter list incomplete: {len(lost)} of {count} never arrived (indices {shown})",
                received=received,
                count=count,
            )
        log.info("read %d parameters", count)
        return received

    def _request_param_name(self, sysid: int, compid: int, name: str) -> None:
        pid = name.encode("ascii")
        self._transport.send(lambda mav: mav.param_request_read_send(sysid, compid, pid, -1))

    def _request_param_index(self, sysid: int, compid: int, index: int) -> None:
        self._transport.send(lambda mav: mav.param_request_read_send(sysid, compid, b"", index))

    def write_param(self, name: str, value: float, retries: int = 7, timeout_s: float = 1.0) -> float:
        """PARAM_SET as float32, verified by a PARAM_VALUE echo of ``name``; up to ``retries`` more attempts.

        Each attempt waits ``timeout_s`` for an echo. An echo with the value sent ends it (success; also a
        late echo of an earlier attempt). An echo with another value may be the answer to someone else's
        request (a ground station reading the same name): the PARAM_SET is re-sent at once, and only when
        the attempts are used up with a differing value as the last answer is it a wrong value. Float
        parameters compare as float32 (2 ulp); integer parameters (type from the echo or the cache) by value.
        Returns the stored value.

        Raises
        ------
        ParameterTimeoutError
            No echo at all: the write may or may not have been applied.
        ParameterMissingError
            PARAM_ERROR DOES_NOT_EXIST (ArduPilot 4.7).
        ParameterError
            The vehicle stored another value, or answered another PARAM_ERROR (e.g. permission denied).
        """
        if not math.isfinite(value):
            raise ParameterError(f"refusing to write {name} = {value!r} (not finite)")
        sysid, compid = self._transport.target()
        pid = name.encode("ascii")
        with self._transport.cond:
            cached = self._param_cache.get(name)
        ptype = cached[1] if cached is not None else PARAM_TYPE_REAL32
        if is_integer_type(ptype) and float(value) != round(value):
            raise ParameterError(f"{name} is an integer parameter; cannot store {value!r}")
        sent = float32(value)
        last_other: float | None = None

        def match(m: Any) -> bool:
            if str(m.param_id) != name:
                return False
            return m.get_type() == "PARAM_VALUE" or self._param_error_for_us(m)

        attempts = 1 + max(0, retries)
        with self._transport.subscribe({"PARAM_VALUE", "PARAM_ERROR"}, match) as q:
            for attempt in range(1, attempts + 1):
                self._transport.send(lambda mav: mav.param_set_send(sysid, compid, pid, sent, ptype))
                msg = get_before(q, time.monotonic() + timeout_s)
                if msg is None:
                    log.warning("write %s = %r: no echo (attempt %d/%d)", name, sent, attempt, attempts)
                    continue
                if msg.get_type() == "PARAM_ERROR":
                    code = int(msg.error)
                    err = ParameterMissingError if code == PARAM_ERROR_DOES_NOT_EXIST else ParameterError
                    raise err(
                        f"write of parameter {name} = {value!r} refused: vehicle answered PARAM_ERROR "
                        f"{_param_error_name(code)} (attempt {attempt}/{attempts})"
                    )
                got, gtype = float(msg.param_value), int(msg.param_type)
                if values_match(sent, got, gtype):
                    log.info("wrote %s = %r (verified, attempt %d)", name, got, attempt)
                    return got
                last_other = got
                log.warning("write %s = %r: echo shows %r (attempt %d/%d)", name, sent, got, attempt, attempts)
        if last_other is None:
            raise ParameterTimeoutError(
                f"write of parameter {name} not verified: sent {value!r} (float32 {sent!r}), got no echo after "
                f"{attempts} attempt(s) of {timeout_s:g} s on {self._transport.connection}; the write may or may not "
                "have been applied"
            )
        raise ParameterError(
            f"write of parameter {name} not verified: sent {value!r} (float32 {sent!r}), "
            f"got vehicle stored {last_other!r} after {attempts} attempt(s)"
        )
