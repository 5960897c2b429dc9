"""Parameter helpers shared by every link: float32 comparison and look-up by several names.

The wire protocol itself (PARAM_REQUEST_READ / _LIST / PARAM_SET and their PARAM_VALUE answers) is in
:class:`selfosc_mav.link.mavlink.MavlinkLink`; :class:`selfosc_mav.link.fake.FakeLink` imitates it.

ArduPilot stores every parameter value as a float on the wire ("C_CAST" encoding, reference §6.1), so a
write is verified by comparing float32s: the value we sent rounded to float32 against the value echoed.
Integer parameters compare by value.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np

from selfosc_mav.errors import ParameterError
from selfosc_mav.link.base import VehicleLink

#: MAV_PARAM_TYPE values.
PARAM_TYPE_UINT8 = 1
PARAM_TYPE_INT8 = 2
PARAM_TYPE_UINT16 = 3
PARAM_TYPE_INT16 = 4
PARAM_TYPE_UINT32 = 5
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9
INTEGER_PARAM_TYPES = frozenset({1, 2, 3, 4, 5, 6, 7, 8})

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


def read_param_any(link: VehicleLink, names: Sequence[str], timeout_s: float = 3.0) -> tuple[str, float]:
    """Read the first parameter of ``names`` that the vehicle has; returns ``(name, value)``.

    Example: ``read_param_any(link, PARAM_ALIASES["gcs_sysid"])`` → ``("SYSID_MYGCS", 255.0)`` on ArduSub 4.6.

    Raises
    ------
    ParameterError
        None of the names exists (the message lists them).
    LinkTimeoutError
        The link itself is lost (propagated from ``read_param``).
    """
    if not names:
        raise ParameterError("read_param_any needs at least one parameter name")
    problems: list[str] = []
    for name in names:
        try:
            return name, link.read_param(name, timeout_s=timeout_s)
        except ParameterError as exc:
            problems.append(f"{name}: {exc}")
    raise ParameterError(f"none of the parameters {', '.join(names)} exists on the vehicle ({'; '.join(problems)})")


def resolve_param_name(link: VehicleLink, names: Sequence[str], timeout_s: float = 3.0) -> str:
    """The first of ``names`` that the vehicle has (see :func:`read_param_any`)."""
    return read_param_any(link, names, timeout_s=timeout_s)[0]
