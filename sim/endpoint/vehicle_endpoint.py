"""The MAVLink vehicle: an ArduSub-style endpoint around :class:`sim.physics.Plant`.

Everything a ground station sees is emulated from ``shared/reference/ardusub-mavlink.md`` (section numbers
below refer to it) with the wire rules of ``docs/contracts.md``. One UDP socket; the vehicle answers every
peer that sent to it (plus an ``--out`` address). All timestamps are vehicle time; vehicle time runs paced
by the wall clock × ``speedup``, or in lock-step with the GCS's RC overrides (contracts.md, "Lock-step").

Deliberate, documented deviations (sim/README.md): by default an expired or released RC override reads neutral
1500 µs (ArduSub latches the last value when no RC receiver was ever seen, on expiry and on a release with 0
alike — ``--override-expiry latch`` selects that); one UDP port serves several ranked peers (see
:meth:`VehicleEndpoint._admit`); override expiry and the GCS failsafe fire only when *both* vehicle time and wall
time since the last input exceed the timeout, so ``--speedup`` does not make a live GCS look lost; override PWM outside
800..2200 µs is rejected (counted) instead of being clamped to full stick.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.endpoint.clock import LockstepReplies
from sim.endpoint.commands import Commands
from sim.endpoint.failsafe import GcsFailsafe
from sim.endpoint.flight_control import FlightControl
from sim.endpoint.options import Peer, SimOptions
from sim.endpoint.param_server import ParamServer
from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.rc_input import RcInput
from sim.endpoint.state import (
    SEV_INFO,
    SEV_WARNING,
    VehicleState,
)
from sim.endpoint.telemetry import Telemetry
from sim.params import ParamStore
from sim.profile import VehicleProfile
from sim.signing import now_timestamp

log = logging.getLogger("sim.endpoint")  # one logger name for the whole endpoint, as before the split

#: Message types that make a peer one that "talks to the vehicle" (rank 2).
TALKING = frozenset({"RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "PARAM_SET", "PARAM_REQUEST_READ",
                     "PARAM_REQUEST_LIST", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_ATTITUDE_TARGET",
                     "SET_POSITION_TARGET_GLOBAL_INT", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL"})
#: Always accepted, even with MAV_OPTIONS bit 0 or signing (GCS_MAVLINK::accept_packet, GCS_Signing.cpp).
RADIO_MSGS = frozenset({"RADIO_STATUS", "RADIO"})


def message_handlers(*roles: object) -> dict[str, Callable[[Any, int], None]]:
    """Message type → handler: every ``on_<MESSAGE_TYPE>(msg, src)`` method of the roles."""
    return {name.removeprefix("on_"): getattr(role, name) for role in roles for name in dir(role)
            if name.startswith("on_")}


class _Writer:
    """File-like sink for pymavlink: sends each packed message to every live peer."""

    def __init__(self, vehicle: VehicleEndpoint) -> None:
        self.vehicle = vehicle

    def write(self, buf: bytes) -> None:
        self.vehicle._sendto_peers(buf)


class VehicleEndpoint:
    """An ArduSub-style vehicle on one UDP socket.

    Parameters
    ----------
    profile : VehicleProfile
        Plant truth.
    params : ParamStore
        The parameter table (already loaded from the params file, if any).
    options : SimOptions
    sock : socket.socket
        Bound UDP socket (non-blocking is set here).
    out_addr : (host, port) or None
        A GCS address to send to from the start (``--out``).
    """

    def __init__(self, profile: VehicleProfile, params: ParamStore, options: SimOptions,
                 sock: socket.socket, out_addr: tuple[str, int] | None = None) -> None:
        self.sock = sock
        sock.setblocking(False)
        self.out_addr = out_addr
        self.peers: dict[tuple[str, int], Peer] = {}
        self._scratch = mavlink.MAVLink(None)  # parses datagrams of addresses that are not peers (yet)
        self._scratch.robust_parsing = True
        self._peers_checked = 0.0
        self.state = VehicleState(profile, params, options, _Writer(self))
        self.rc = RcChannels(self.state)
        self.telemetry = Telemetry(self.state, self.rc)
        self.flight = FlightControl(self.state, self.rc)
        self.commands = Commands(self.state, self.telemetry, self.flight)
        self.failsafe = GcsFailsafe(self.state, self.commands)
        self.lockstep = LockstepReplies(self.state, self.rc)
        self.rc_input = RcInput(self.state, self.rc, self.lockstep, self.failsafe)
        self.param_server = ParamServer(self.state, self.telemetry, self._refresh_config)
        # lock-step state
        self.awaiting_reply = False
        self.frame_wall = 0.0
        self.fallback_reported = False
        self.paused = options.start_paused
        self._lockstep_active = False
        self.wall_anchor = time.monotonic()
        self.veh_anchor_us = 0
        self._rc_div = max(1, round(options.rate_hz / 50.0))
        self._fs_div = max(1, round(options.rate_hz * 0.3))
        self._refresh_config()
        self._handlers = message_handlers(self, self.telemetry, self.commands, self.failsafe, self.rc_input,
                                          self.param_server)

    # ------------------------------------------------------------------ configuration
    def _refresh_config(self) -> None:
        self.state.refresh_config()
        self.rc.configure()
        self.flight.configure()

    # ------------------------------------------------------------------ output
    def _sendto_peers(self, buf: bytes) -> None:
        targets: Iterable[tuple[str, int]] = self.peers.keys()
        if self.out_addr is not None and self.out_addr not in self.peers:
            targets = [*self.peers.keys(), self.out_addr]
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                self.state.stats.add("send_errors")

    # ------------------------------------------------------------------ time stepping
    def step(self) -> bool:
        """One physics step (and the ticks due); returns True if a telemetry frame was emitted."""
        self.state.step_count += 1
        self.rc_input.apply_deferred()
        self.rc_input.apply_due_overrides()
        if self.state.step_count % self._rc_div == 0:
            self.rc.expire()
        if self.state.step_count % self._fs_div == 0:
            self.failsafe.tick()
        dt_s = self.state.dt_us / 1e6
        self.flight.update(dt_s)
        self.state.plant.step(self.state.u_yaw, self.state.u_heave)
        self.state.t_us += self.state.dt_us
        return self.telemetry.emit_due()

    def reanchor(self) -> None:
        self.wall_anchor = time.monotonic()
        self.veh_anchor_us = self.state.t_us

    def run(self, stop: Callable[[], bool] | None = None) -> None:
        """Serve until :attr:`running` is cleared (signal handler) or ``stop()`` returns True."""
        self.state.statustext(SEV_INFO, "ArduSub V4.5.7 (selfosc-sim)")
        self.state.statustext(SEV_INFO, f"Frame: VECTORED, profile {self.state.profile.name}")
        self.telemetry.send_heartbeat()
        self.telemetry.next_heartbeat_us = 1_000_000
        self.reanchor()
        speed = self.state.opt.speedup * 1e6  # vehicle µs per wall second
        while self.state.running and not (stop is not None and stop()):
            self._poll(0.0)
            if self.state.verifier is not None:  # our signing timestamp follows the clock (ArduPilot: GPS time)
                self.state.mav.signing.timestamp = max(self.state.mav.signing.timestamp, now_timestamp())
            self.param_server.send_queued()
            now = time.monotonic()
            if now - self.telemetry.last_heartbeat_wall > 1.0:
                self.telemetry.send_heartbeat()  # keep links alive while vehicle time waits
            if self.awaiting_reply:
                if self.lockstep.reply_received or self.rc_input.release_pending:
                    self.awaiting_reply = False
                elif now - self.frame_wall >= self.state.opt.lockstep_fallback_s:
                    self.awaiting_reply = False
                    self._fallback()
                else:
                    self._poll(min(0.05, self.state.opt.lockstep_fallback_s - (now - self.frame_wall)))
                    continue
                self._advance_lockstep()
                continue
            if self.paused:
                if not self.rc.override_active() and not self.rc_input.has_pending():
                    self._poll(0.05)
                    continue
                self.paused = False
                self.reanchor()
            if self.state.opt.lockstep and self.rc.override_active():
                self._lockstep_active = True
                if self.state.opt.lockstep_window > 1 and self.telemetry.frame_interval_us > 0:
                    self._windowed_lockstep(now, speed)
                else:
                    self._advance_lockstep()
                continue
            if self._lockstep_active:
                self._lockstep_active = False
                self.lockstep.outstanding.clear()
                self.lockstep.clock_peer = None
                self.reanchor()
            target_us = self.veh_anchor_us + (now - self.wall_anchor) * speed
            if target_us - self.state.t_us > 0.25 * speed:
                log.info("pacing fell %.3f s (wall) behind at t=%.3f s; re-anchored",
                         (target_us - self.state.t_us) / speed, self.state.t_us / 1e6)
                self.state.stats.add("overruns")
                self.reanchor()
                target_us = self.state.t_us + self.state.dt_us
            n = 0
            while self.state.t_us + self.state.dt_us <= target_us and n < 64:
                self.step()
                n += 1
                if self.state.opt.lockstep and self.rc.override_active():
                    break
            if n == 64 or (self.state.opt.lockstep and self.rc.override_active()):
                continue
            # sleep until the next step is due (or a packet arrives)
            wait = ((self.state.t_us + self.state.dt_us - self.veh_anchor_us) / speed
                    - (time.monotonic() - self.wall_anchor))
            if wait > 0:
                self._poll(min(wait, 0.05))

    def _step_to_frame(self) -> None:
        """Physics steps up to and including the next frame (or one step if nothing is streamed)."""
        for _ in range(100000):
            if self.step():
                break
            if self.telemetry.frame_interval_us == 0:
                break

    def _advance_lockstep(self) -> None:
        """Strict lock-step: step to the next frame, emit it, then wait for the GCS's reply (if an override is
        active)."""
        self._step_to_frame()
        if self.rc.override_active():
            self.awaiting_reply = True
            self.lockstep.reply_received = False
            self.frame_wall = time.monotonic()

    def _windowed_lockstep(self, now: float, speed: float) -> None:
        """Lock-step with a window of N unanswered frames, paced by ``speedup`` (sim/README.md, "Lock-step").

        A frame is emitted when it is due by the wall clock × speedup and fewer than N frames are unanswered;
        each override from the lock-step GCS answers the oldest unanswered frame, and a frame unanswered for
        ``lockstep_fallback_s`` wall seconds counts as lost (a fallback). So a lost override or telemetry frame
        costs nothing until N are missing at once, and the loop delay is the link's round trip.
        """
        fallback = self.state.opt.lockstep_fallback_s
        while self.lockstep.outstanding and now - self.lockstep.outstanding[0] >= fallback:
            self.lockstep.outstanding.popleft()
            self._fallback()
        if self.rc_input.release_pending:
            self.lockstep.outstanding.clear()
        target_us = self.veh_anchor_us + (now - self.wall_anchor) * speed
        if target_us - self.state.t_us > 0.25 * speed:  # held back by a full window (or load): no catch-up burst
            self.reanchor()
            target_us = float(self.state.t_us)
        window_open = len(self.lockstep.outstanding) < self.state.opt.lockstep_window
        if window_open and self.telemetry.next_frame_us <= target_us + self.state.dt_us // 2:
            self._step_to_frame()
            if self.rc.override_active():
                self.lockstep.outstanding.append(time.monotonic())
            return
        waits = [0.05]
        if window_open:
            waits.append((self.telemetry.next_frame_us - target_us) / speed)
        if self.lockstep.outstanding:
            waits.append(fallback - (now - self.lockstep.outstanding[0]))
        self._poll(max(0.0, min(waits)))

    def _fallback(self) -> None:
        """A lock-step frame went unanswered for the fallback time: count it, say so once."""
        self.state.stats.add("lockstep_fallbacks")
        if not self.fallback_reported:
            self.fallback_reported = True
            self.state.statustext(SEV_WARNING, "Lockstep: no override reply, wall-clock fallback")

    # ------------------------------------------------------------------ input
    def _poll(self, timeout: float) -> None:
        if timeout > 0:
            try:
                ready, _, _ = select.select([self.sock], [], [], timeout)
            except (OSError, ValueError):
                return
            if not ready:
                return
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.state.stats.add("recv_errors")
                break
            self._datagram(data, addr)

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.monotonic()
        peer = self.peers.get(addr)
        parser = peer.parser if peer is not None else self._scratch
        reset = False
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises MAVError and others on malformed input
            self.state.stats.add("parse_errors")
            msgs, reset = [], True
        else:
            if parser.buf_len() > 0:  # a datagram ended inside a packet: drop the rest, start clean
                self.state.stats.add("truncated")
                reset = True
        if reset:
            if peer is not None:
                peer.parser = _new_parser()
            else:
                self._scratch = _new_parser()
        accepted: list[Any] = []
        well_formed = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.state.stats.add("bad_data")
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):  # an id outside the dialect: no CRC check was possible
                self.state.stats.add("unknown_messages")
                continue
            well_formed = True
            if self._accept(msg):
                accepted.append(msg)
        if peer is None:
            if not well_formed:
                return  # garbage from a stranger: no peer, nothing sent back
            peer = self._admit(addr, self._rank(accepted), now)
        if peer is not None:
            peer.last_seen = now
            peer.rank = max(peer.rank, self._rank(accepted))
        self.state.sender = addr
        for msg in accepted:
            try:
                self._handle(msg)
            except Exception:
                self.state.stats.add("handler_errors")
                log.exception("error handling %s", msg.get_type())
        self.state.sender = None
        if now - self._peers_checked > 1.0:
            self._peers_checked = now
            for a in [a for a, p in self.peers.items() if now - p.last_seen > self.state.opt.peer_timeout_s]:
                del self.peers[a]

    def _accept(self, msg: Any) -> bool:
        """Signing (when a key is set) and MAV_OPTIONS bit 0 (only GCS system ids), as ArduPilot filters."""
        if self.state.verifier is not None:
            ok, reason, stamp = self.state.verifier.check(msg, self.state.mav.signing.timestamp)
            if not ok:
                self.state.stats.add("signing_rejected")
                self.state.stats.add(f"signing_{reason}")
                return False
            if stamp > self.state.mav.signing.timestamp:  # "our next timestamp must be at least this timestamp"
                self.state.mav.signing.timestamp = stamp
        if self.state.gcs_only:
            src = msg.get_srcSystem()
            if src not in (self.state.gcs_sysid, self.state.mav.srcSystem) and msg.get_type() not in RADIO_MSGS:
                self.state.stats.add("wrong_sysid")
                return False
        return True

    def _rank(self, msgs: list[Any]) -> int:
        """Rank a datagram's accepted messages earn its sender (see :class:`Peer`)."""
        rank = 0
        for msg in msgs:
            mtype = msg.get_type()
            src = msg.get_srcSystem()
            if mtype in TALKING:
                target = getattr(msg, "target_system", getattr(msg, "target", 0))
                gcs_only = mtype in ("RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL")
                if target in (0, self.state.mav.srcSystem) and (src == self.state.gcs_sysid or not gcs_only):
                    return 2
            elif mtype == "HEARTBEAT" and src == self.state.gcs_sysid:
                rank = 1
        return rank

    def _admit(self, addr: tuple[str, int], rank: int, now: float) -> Peer | None:
        """Make ``addr`` a peer, if there is room: when all ``max_peers`` places are taken, the newcomer replaces
        the lowest-ranked, longest-silent peer that either ranks below it or was silent for ``peer_grace_s``;
        otherwise it is refused (its messages are still handled, it just gets no telemetry). So a flood from
        many source ports cannot push out a GCS that keeps talking."""
        if len(self.peers) >= self.state.opt.max_peers:
            victim: tuple[str, int] | None = None
            best: tuple[int, float] | None = None
            for a, p in self.peers.items():
                if p.rank < rank or now - p.last_seen > self.state.opt.peer_grace_s:
                    key = (p.rank, p.last_seen)
                    if best is None or key < best:
                        victim, best = a, key
            if victim is None:
                self.state.stats.add("peers_refused")
                return None
            del self.peers[victim]
            self.state.stats.add("peers_evicted")
            log.info("peer %s:%d replaced by %s:%d", *victim, *addr)
        peer = self.peers[addr] = Peer(_new_parser(), now, rank)
        log.info("new peer %s:%d", *addr)
        self._greet(addr)  # at once instead of up to 1 s later
        return peer

    def _greet(self, addr: tuple[str, int]) -> None:
        """A HEARTBEAT to one new peer only (a flood of newcomers must not multiply traffic to everyone)."""
        try:
            self.sock.sendto(self.telemetry.heartbeat_msg().pack(self.state.mav), addr)
        except OSError:
            self.state.stats.add("send_errors")

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.state.stats.add("bad_data")
            return
        src = msg.get_srcSystem()
        handler = self._handlers.get(mtype)
        if handler is None:
            self.state.stats.add("unhandled")
            return
        handler(msg, src)

def _new_parser() -> Any:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser
