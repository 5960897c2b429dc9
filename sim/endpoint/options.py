"""The simulator's run-time options and the small records its parts share: a peer, the unusual-event counters."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any


@dataclass
class SimOptions:
    """Run-time options (the CLI fills these)."""

    rate_hz: float = 400.0
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_fallback_s: float = 0.25
    seed: int = 0
    autopilot: str = "ipd"
    override_expiry: str = "neutral"
    firmware: str = "4.6"
    """ArduSub era the vehicle imitates: parameter names (sim.params.param_table) and AUTOPILOT_VERSION."""
    start_paused: bool = False
    """Vehicle time stays at 0 until the first RC override (reproducible lock-step runs from boot)."""
    peer_timeout_s: float = 30.0
    max_peers: int = 16
    """Peers the vehicle answers at once (bounded memory and send load); see
    :meth:`sim.endpoint.peers.PeerTable.admit`."""
    peer_grace_s: float = 3.0
    """A newcomer may take the place of a peer of its own rank only once that peer was silent this long."""
    lockstep_window: int = 1
    """Frames that may be unanswered at once in lock-step: 1 = strict (wait for each reply); N > 1 = paced
    by ``speedup``, waiting only when N frames are unanswered (sim/README.md, "Lock-step")."""
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing secret: when set, sign everything and accept only signed input (sim.signing)."""
    origin_offset_m: float | None = None
    """How far the EKF origin lies below home [m]; None = the autopilot's default (:data:`ORIGIN_OFFSET_M`).
    ArduSub sets home and origin from the baro at different moments, so its ALT_HOLD controller (origin frame,
    LOCAL_POSITION_NED) and relative_alt (home frame) differ by a constant: relative_alt + LOCAL_POSITION_NED.z
    = −origin_offset_m (firmware traces: −0.049 m on one boot; README "Depth measurements")."""
    command_latency_s: float = 0.0
    """Uplink delay [s of vehicle time]: a received RC override takes effect (and shows in RC_CHANNELS) this
    much later, as over a slow network. The measurement latency is the profile's ``sensors.latency_s``."""


@dataclass
class Peer:
    """A UDP address the vehicle answers: its parser, when it was last heard from, and its rank.

    Rank 0: sent well-formed MAVLink; 1: a HEARTBEAT from the GCS system id; 2: talked to the vehicle (RC
    override, MANUAL_CONTROL, parameters, commands, setpoints). Only accepted (signed, when signing is required)
    messages raise the rank.
    """

    parser: Any
    last_seen: float
    rank: int = 0


@dataclass
class Stats:
    """Counters of everything unusual; shown in SYS_STATUS errors_* and logged on exit."""

    counts: Counter[str] = field(default_factory=Counter)

    def add(self, what: str, n: int = 1) -> None:
        self.counts[what] += n


#: Default home-vs-origin offset per autopilot [m]: the firmware's 0.049 m of the traces rounded; 0 for the
#: native I-PD (its hold and relative_alt share one frame, as before).
ORIGIN_OFFSET_M = {"ardusub": 0.05, "ipd": 0.0}


def origin_offset_m(options: SimOptions) -> float:
    """The home-vs-origin offset [m] the vehicle runs with (the option, else the autopilot's default)."""
    if options.origin_offset_m is not None:
        return options.origin_offset_m
    return ORIGIN_OFFSET_M.get(options.autopilot, 0.0)
