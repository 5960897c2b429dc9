"""Parameter helpers shared by every link: float32 comparison, presence and look-up by several names.

The wire protocol itself (PARAM_REQUEST_READ / _LIST / PARAM_SET and their PARAM_VALUE answers) is in
:class:`selfosc_mav.link.param_protocol.ParameterProtocol` (the parameter role of
:class:`selfosc_mav.link.mavlink.MavlinkLink`); the test fake ``tests.support.fake_link.FakeLink`` imitates it.

"No answer" is never "no such parameter". ArduSub ≤ 4.6 does not answer a PARAM_REQUEST_READ of an unknown
name at all; 4.7 answers PARAM_ERROR DOES_NOT_EXIST (libraries/GCS_MAVLink/GCS_Param.cpp, param_io_timer and
send_parameter_async_replies). So a parameter is *missing* only when the vehicle said so (PARAM_ERROR) or
its complete parameter list lacks the name (:func:`param_presence`); silence after every retry is a
:class:`~selfosc_mav.errors.ParameterTimeoutError`.

ArduPilot stores every parameter value as a float on the wire ("C_CAST" encoding, reference §6.1), so a
write is verified by comparing float32s: the value we sent rounded to float32 against the value echoed.
Integer parameters compare by value.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from selfosc_mav.errors import ParameterError, ParameterMissingError, ParameterTimeoutError
from selfosc_mav.link.base import ParameterAccess

log = logging.getLogger(__name__)

#: MAV_PARAM_TYPE values.
PARAM_TYPE_UINT8 = 1
PARAM_TYPE_INT8 = 2
PARAM_TYPE_UINT16 = 3
PARAM_TYPE_INT16 = 4
PARAM_TYPE_UINT32 = 5
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9
INTEGER_PARAM_TYPES = frozenset({1, 2, 3, 4, 5, 6, 7, 8})
#: MAV_PARAM_ERROR_DOES_NOT_EXIST (ArduPilot 4.7 answers a read or set of an unknown name with it).
PARAM_ERROR_DOES_NOT_EXIST = 1

#: Names one quantity has had in different firmware versions, newest first (reference, version caveat).
PARAM_ALIASES: dict[str, tuple[str, ...]] = {
    "gcs_sysid": ("MAV_GCS_SYSID", "SYSID_MYGCS"),
    "vehicle_sysid": ("MAV_SYSID", "SYSID_THISMAV"),
}


def float32(value: float) -> float:
    """``value`` rounded to the nearest IEEE float32 (what travels in PARAM_SET/PARAM_VALUE)."""
    return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])


def is_integer_type(param_type: int) -> bool:
    """True for the MAV_PARAM_TYPE integer types."""
    return int(param_type) in INTEGER_PARAM_TYPES


def values_match(sent: float, echoed: float, param_type: int = PARAM_TYPE_REAL32) -> bool:
    """Whether an echoed parameter value confirms the one sent.

    Integer parameters: equal as float32 (i.e. by value). Float parameters: equal within 2 float32 ulps of
    the larger magnitude (covers a firmware that rounds differently, not a clamped or different value).
    """
    a, b = float32(sent), float32(echoed)
    if math.isnan(a) or math.isnan(b):
        return False
    if a == b:
        return True
    if is_integer_type(param_type):
        return False
    tol = 2.0 * float(np.spacing(np.float32(max(abs(a), abs(b)))))
    return abs(a - b) <= tol


@dataclass
class ParamReads:
    """Outcome of reading several parameters by name (``ParameterAccess.read_params``)."""

    values: dict[str, float] = field(default_factory=dict)
    """Answered with PARAM_VALUE."""
    errors: dict[str, int] = field(default_factory=dict)
    """Answered with PARAM_ERROR (MAV_PARAM_ERROR code; 1 = DOES_NOT_EXIST)."""
    unanswered: list[str] = field(default_factory=list)
    """No answer within the deadline (may well exist)."""
    requests: int = 0
    """PARAM_REQUEST_READ messages sent."""


class ParameterListIncompleteError(ParameterTimeoutError):
    """The full parameter list did not arrive complete within its deadline; ``received`` holds what did."""

    def __init__(self, message: str, received: Mapping[str, float], count: int) -> None:
        super().__init__(message)
        self.received = dict(received)
        self.count = count


#: Part of :func:`param_presence`'s deadline given to the reads by name (clamped to 2..5 s: with a request
#: re-sent every 0.4 s, 5 s is 12 tries, which a present name survives at 20 % loss each way with
#: probability 1 − 0.36¹²); the rest is for the full list, which alone can prove a silent name missing.
_READ_SHARE = 0.1
_READ_MIN_S = 2.0
_READ_MAX_S = 5.0


def _read_window(timeout_s: float) -> float:
    return min(_READ_MAX_S, max(_READ_MIN_S, _READ_SHARE * timeout_s))


def _read_by_name(
    link: ParameterAccess, names: Sequence[str], timeout_s: float
) -> tuple[dict[str, float], set[str], list[str]]:
    """(values, missing, undecided) from reading the names with retries, all at once (``read_params``)."""
    values: dict[str, float] = {}
    missing: set[str] = set()
    undecided: list[str] = []
    reads = link.read_params(names, timeout_s=timeout_s)
    values.update(reads.values)
    for name, code in reads.errors.items():
        if code == PARAM_ERROR_DOES_NOT_EXIST:
            missing.add(name)
        else:
            undecided.append(name)
    undecided.extend(reads.unanswered)
    return values, missing, [n for n in names if n in set(undecided)]


def _decide_from_list(link: ParameterAccess, undecided: Sequence[str], timeout_s: float) -> dict[str, bool]:
    """Presence of ``undecided`` names from the full parameter list (only a complete list proves absence)."""
    log.info("parameters %s unanswered: reading the full parameter list to decide", ", ".join(undecided))
    try:
        params = link.read_all_params(timeout_s=max(1.0, timeout_s))
    except ParameterListIncompleteError as exc:
        found = {n: True for n in undecided if n in exc.received}
        still = [n for n in undecided if n not in found]
        if not still:
            return found
        raise ParameterTimeoutError(
            f"cannot tell whether the vehicle has {', '.join(still)}: no answer to reading them by name, and "
            f"the parameter list stayed incomplete ({len(exc.received)} of {exc.count})"
        ) from exc
    except ParameterError as exc:
        raise ParameterTimeoutError(
            f"cannot tell whether the vehicle has {', '.join(undecided)}: no answer to reading them by name, "
            f"and the parameter list could not be read ({exc})"
        ) from exc
    return {n: n in params for n in undecided}


def param_presence(link: ParameterAccess, names: Sequence[str], timeout_s: float = 60.0) -> dict[str, bool]:
    """Which of ``names`` the vehicle has: ``{name: True (present) | False (definitely missing)}``.

    Each name is read with retries (PARAM_VALUE → present, PARAM_ERROR DOES_NOT_EXIST → missing). A name
    still unanswered is looked up in the complete parameter list (``read_all_params``, which re-requests
    missing indices): only a complete list without the name makes it missing. Works on lossy links
    (each request re-sent until answered); the reads by name get a tenth of ``timeout_s`` (2..5 s), the
    list the rest.

    Raises
    ------
    ParameterTimeoutError
        Some names could not be decided within ``timeout_s`` (the message names them). Never a guess.
    """
    wanted = list(dict.fromkeys(names))
    if not wanted:
        return {}
    deadline = time.monotonic() + timeout_s
    values, missing, undecided = _read_by_name(link, wanted, _read_window(timeout_s))
    out = {n: True for n in values}
    out.update({n: False for n in missing})
    if undecided:
        out.update(_decide_from_list(link, undecided, deadline - time.monotonic()))
    result = {n: out[n] for n in wanted}
    log.info("parameter presence: %s", ", ".join(f"{n}={'yes' if v else 'no'}" for n, v in result.items()))
    return result


def read_param_any(link: ParameterAccess, names: Sequence[str], timeout_s: float = 30.0) -> tuple[str, float]:
    """Read the first parameter of ``names`` that the vehicle has; returns ``(name, value)``.

    Example: ``read_param_any(link, PARAM_ALIASES["gcs_sysid"])`` → ``("SYSID_MYGCS", 255.0)`` on ArduSub 4.6.
    "First" is in the order given (newest name first): an earlier name that did not answer is decided by
    :func:`param_presence` semantics (the full list) before a later one is used.

    Raises
    ------
    ParameterMissingError
        None of the names exists (the vehicle said so, or its complete list lacks them all).
    ParameterTimeoutError
        It could not be decided within ``timeout_s``.
    """
    if not names:
        raise ParameterError("read_param_any needs at least one parameter name")
    wanted = list(dict.fromkeys(names))
    deadline = time.monotonic() + timeout_s
    values, _missing, undecided = _read_by_name(link, wanted, _read_window(timeout_s))
    first_present = next((n for n in wanted if n in values), None)
    before = wanted if first_present is None else wanted[: wanted.index(first_present)]
    open_before = [n for n in before if n in undecided]
    if open_before:
        decided = _decide_from_list(link, open_before, deadline - time.monotonic())
        present_before = [n for n in open_before if decided[n]]
        if present_before:
            name = present_before[0]
            return name, link.read_param(name, timeout_s=max(3.0, deadline - time.monotonic()))
    if first_present is not None:
        return first_present, values[first_present]
    raise ParameterMissingError(f"none of the parameters {', '.join(wanted)} exists on the vehicle")


def resolve_param_name(link: ParameterAccess, names: Sequence[str], timeout_s: float = 30.0) -> str:
    """The first of ``names`` that the vehicle has (see :func:`read_param_any`)."""
    return read_param_any(link, names, timeout_s=timeout_s)[0]
