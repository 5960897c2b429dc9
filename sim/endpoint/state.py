"""What every role of the endpoint reads or changes: vehicle time, mode, arming, outputs, the MAVLink encoder.

The roles (telemetry, RC input, commands, parameters, dispatch, clock) each hold a reference to one
:class:`VehicleState` instead of to each other's attributes, so what is shared is written down in one place.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.endpoint.options import SimOptions, Stats, origin_offset_m
from sim.params import ParamStore
from sim.physics import Measurement, Plant
from sim.profile import VehicleProfile
from sim.signing import Verifier, configure_outgoing

log = logging.getLogger("sim.endpoint")

# ArduSub mode numbers (mode.h) and which need a position estimate (§1.2).
MODES: dict[int, str] = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 7: "CIRCLE",
                         9: "SURFACE", 16: "POSHOLD", 19: "MANUAL", 20: "MOTOR_DETECT", 21: "SURFTRAK"}  # fmt: skip
MODE_STABILIZE, MODE_ACRO, MODE_ALT_HOLD, MODE_SURFACE, MODE_MANUAL = 0, 1, 2, 9, 19
NEEDS_POSITION = {3, 4, 7, 16}
GUIDED_FLAG_MODES = {3, 4, 7, 16}
HEADING_HOLD_MODES = {MODE_STABILIZE, MODE_ALT_HOLD, MODE_SURFACE}

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6


class Sink(Protocol):
    """Where packed messages go (the peer table): pymavlink writes each one with ``write``."""

    def write(self, buf: bytes) -> None: ...


class VehicleState:
    """The vehicle as its roles share it.

    Parameters
    ----------
    profile, params, options
        As given to :class:`sim.endpoint.vehicle_endpoint.VehicleEndpoint`.
    sink : Sink
        Receives every packed outgoing message (sends it to the peers).
    stats : Stats
        The counters of everything unusual.
    """

    def __init__(
        self, profile: VehicleProfile, params: ParamStore, options: SimOptions, sink: Sink, stats: Stats
    ) -> None:
        self.profile = profile
        self.params = params
        self.opt = options
        self.stats = stats
        self.dt_us = round(1e6 / options.rate_hz)
        self.origin_offset_m = origin_offset_m(options)
        """How far the EKF origin lies below home [m] (the plant's depth is below home)."""
        self.plant = Plant(profile, self.dt_us / 1e6, seed=options.seed)
        self.t_us = 0
        self.step_count = 0
        self.boot_unix_us = int(time.time() * 1e6)
        self.mav = mavlink.MAVLink(sink, srcSystem=params.get_int("SYSID_THISMAV"), srcComponent=1)
        self.mav.robust_parsing = True
        self.verifier: Verifier | None = None
        if options.signing_key is not None:
            self.verifier = Verifier(options.signing_key)
            configure_outgoing(self.mav, options.signing_key)
        self.armed = False
        self.mode = MODE_MANUAL
        self.failsafe = False
        self.u_yaw = 0.0
        self.u_heave = 0.0
        self.running = True
        self.sender: tuple[str, int] | None = None  # sender of the datagram being handled
        self.meas_cache: Measurement | None = None
        self.gcs_sysid = 0
        self.gcs_only = False

    def refresh_config(self) -> None:
        """The system ids and the MAVLink source filter, from the parameters."""
        p = self.params
        self.gcs_sysid = p.get_int("SYSID_MYGCS")
        self.gcs_only = bool(p.get_int("MAV_OPTIONS") & 1)  # GCS_SYSID_ENFORCE
        self.mav.srcSystem = p.get_int("SYSID_THISMAV")

    def statustext(self, severity: int, text: str) -> None:
        log.info("STATUSTEXT %s", text)
        self.mav.statustext_send(severity, text[:50].encode("ascii", "replace"))

    @property
    def meas(self) -> Measurement:
        """Sensor reading for the current vehicle time (computed once per step, when needed)."""
        m = self.meas_cache
        if m is None:
            m = self.meas_cache = self.plant.measure()
        return m

    @property
    def time_boot_ms(self) -> int:
        return self.t_us // 1000

    def for_us(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.mav.srcSystem):
            self.stats.add("wrong_target")
            return False
        return True
