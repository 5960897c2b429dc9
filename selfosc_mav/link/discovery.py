"""Choosing the vehicle a link talks to from the heartbeats its connection hears."""

from __future__ import annotations

import logging
import time

from selfosc_mav.errors import LinkError, LinkTimeoutError
from selfosc_mav.link.base import VehicleIdentity
from selfosc_mav.link.connection import MavlinkConnection
from selfosc_mav.link.heartbeat import VehicleHeartbeat

log = logging.getLogger(__name__)


def wait_vehicle(
    transport: MavlinkConnection,
    heartbeat: VehicleHeartbeat,
    timeout_s: float = 10.0,
    system_id: int | None = None,
    component_id: int | None = None,
    discovery_s: float = 1.2,
) -> VehicleIdentity:
    """Wait for a vehicle HEARTBEAT and choose the vehicle this link talks to (``transport``'s vehicle, whose
    ``heartbeat`` starts from the HEARTBEAT it was chosen by).

    A vehicle is a heartbeat source that is not a GCS and whose autopilot is not MAV_AUTOPILOT_INVALID.
    With ``system_id`` given, the first matching heartbeat wins (with several components of that
    system and no ``component_id``, component 1 is preferred). With no ``system_id``, the link listens
    ``discovery_s`` after the first vehicle heartbeat and raises LinkError listing them if more than
    one vehicle answered.

    Raises
    ------
    LinkTimeoutError
        No matching heartbeat within ``timeout_s`` (names the connection string and the timeout).
    LinkError
        Several vehicles and none chosen.
    """
    start = time.monotonic()
    deadline = start + timeout_s
    first_seen: float | None = None
    with transport.cond:
        while True:
            now = time.monotonic()
            matches = [
                ident
                for (ident, _, _, _) in transport.candidates.values()
                if (system_id is None or ident.system_id == system_id)
                and (component_id is None or ident.component_id == component_id)
            ]
            chosen: VehicleIdentity | None = None
            if matches and system_id is not None:
                if len(matches) == 1:
                    chosen = matches[0]
                else:
                    ones = [m for m in matches if m.component_id == 1]
                    if len(ones) == 1:
                        chosen = ones[0]
                    else:
                        raise LinkError(_several_message(transport, matches, "several components of that system"))
            elif matches:
                if len(matches) > 1:
                    raise LinkError(_several_message(transport, matches, "several vehicles"))
                if first_seen is None:
                    first_seen = now
                if now - first_seen >= discovery_s or now >= deadline:
                    chosen = matches[0]
            if chosen is not None:
                heartbeat.take_discovered(*transport.choose_vehicle(chosen))
                break
            if now >= deadline:
                heard = ", ".join(f"{i.system_id}/{i.component_id}" for i, _, _, _ in transport.candidates.values())
                want = "" if system_id is None else f" from system {system_id}"
                if component_id is not None:
                    want += f" component {component_id}"
                raise LinkTimeoutError(
                    f"no vehicle HEARTBEAT{want} on {transport.connection} within {timeout_s:g} s"
                    + (f" (heard vehicles {heard})" if heard else "")
                )
            wait = deadline - now
            if first_seen is not None:
                wait = min(wait, first_seen + discovery_s - now)
            transport.cond.wait(max(0.01, min(wait, 0.2)))
    log.info(
        "vehicle %d/%d (type %d, autopilot %d) on %s",
        chosen.system_id,
        chosen.component_id,
        chosen.mav_type,
        chosen.autopilot,
        transport.connection,
    )
    return chosen


def _several_message(transport: MavlinkConnection, matches: list[VehicleIdentity], what: str) -> str:
    listing = "; ".join(
        f"system {m.system_id} component {m.component_id} (type {m.mav_type}, autopilot {m.autopilot})"
        for m in sorted(matches, key=lambda m: (m.system_id, m.component_id))
    )
    return f"{what} on {transport.connection}: {listing} — choose one by system_id/component_id"
