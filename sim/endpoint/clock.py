"""Vehicle time: real-time pacing (wall clock × ``speedup``) or lock-step with the GCS's RC overrides.

See contracts.md and sim/README.md, "Lock-step": while an override is active, every telemetry frame waits for
the GCS's next override (strict), or up to ``lockstep_window`` frames may be unanswered at once (window).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from sim.endpoint.dispatch import Dispatcher
from sim.endpoint.param_server import ParamServer
from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.state import SEV_INFO, SEV_WARNING, VehicleState
from sim.endpoint.telemetry import Telemetry
from sim.signing import now_timestamp

if TYPE_CHECKING:  # rc_input imports LockstepReplies from here
    from sim.endpoint.rc_input import RcInput

log = logging.getLogger("sim.endpoint")

#: Wall seconds without an override from the lock-step GCS after which another GCS's overrides answer frames.
CLOCK_SILENT_S = 1.0


class LockstepReplies:
    """Which GCS answers lock-step frames (the clock peer), and the frames still waiting for its reply."""

    def __init__(self, state: VehicleState, rc: RcChannels) -> None:
        self.state = state
        self.rc = rc
        self.clock_peer: tuple[str, int] | None = None  # the GCS whose overrides answer lock-step frames
        self.outstanding: deque[float] = deque()  # wall times of unanswered frames (lock-step window)
        self._clock_wall = 0.0  # wall time of the lock-step GCS's last override
        self.reply_received = False
        self.in_flight = False
        """An override (not a release) is held back by ``--command-latency-s``: received, not applied yet."""

    def engaged(self) -> bool:
        """Lock-step holds vehicle time: an override is active, or one was received and is still held back by
        the uplink delay. Waiting only from when it applies would let vehicle time run free for the whole
        delay after the GCS's first override (at --speedup 20, 0.1 s of vehicle time in 5 ms of wall time):
        those frames became a backlog the GCS answered late, every relay decision a backlog's worth after its
        sample (the override echo's lower bound read 0.101 to 0.19 s against a 0.1 s uplink)."""
        return self.rc.override_active() or self.in_flight

    def reset(self) -> None:
        """Lock-step ended (no override active): no frame is waited for, the next GCS to override leads."""
        self.outstanding.clear()
        self.clock_peer = None

    def defers_sender(self) -> bool:
        """In lock-step with an override active, the sender of this datagram is not the clock peer: its pilot
        input waits for the next physics step (unless the clock peer went quiet, then the sender takes over)."""
        addr = self.state.sender
        if not (self.state.opt.lockstep and self.engaged()) or self.clock_peer in (None, addr):
            return False
        if time.monotonic() - self._clock_wall > CLOCK_SILENT_S:  # the lock-step GCS went quiet: hand over
            self.clock_peer = addr
            return False
        return True

    def reply(self) -> None:
        """An override or MANUAL_CONTROL of the lock-step GCS: it answers the frame waited for (strict) or the
        oldest unanswered frame (window)."""
        if self.clock_peer is None or not self.engaged():
            self.clock_peer = self.state.sender
        self._clock_wall = time.monotonic()
        self.reply_received = True
        if self.outstanding:
            self.outstanding.popleft()


class Clock:
    """Advances vehicle time by physics steps and serves the socket in between.

    Parameters
    ----------
    state : VehicleState
    telemetry : Telemetry
        Frames (what lock-step waits on) and the keep-alive heartbeat.
    rc : RcChannels
        Lock-step runs while an override is active.
    rc_input : RcInput
        Overrides held back by the uplink delay.
    lockstep : LockstepReplies
        Replies to frames.
    dispatch : Dispatcher
        Input, polled between steps.
    param_server : ParamServer
        Sends its queued PARAM_VALUEs between steps.
    step : callable
        One physics step; True if it emitted a telemetry frame.
    """

    def __init__(
        self,
        state: VehicleState,
        telemetry: Telemetry,
        rc: RcChannels,
        rc_input: RcInput,
        lockstep: LockstepReplies,
        dispatch: Dispatcher,
        param_server: ParamServer,
        step: Callable[[], bool],
    ) -> None:
        self.state = state
        self.telemetry = telemetry
        self.rc = rc
        self.rc_input = rc_input
        self.lockstep = lockstep
        self.dispatch = dispatch
        self.param_server = param_server
        self._step = step
        self.awaiting_reply = False
        self.frame_wall = 0.0
        self.fallback_reported = False
        self.paused = state.opt.start_paused
        self._lockstep_active = False
        self.wall_anchor = time.monotonic()
        self.veh_anchor_us = 0

    def reanchor(self) -> None:
        """Pace vehicle time from here: now (wall) is the current vehicle time."""
        self.wall_anchor = time.monotonic()
        self.veh_anchor_us = self.state.t_us

    def run(self, stop: Callable[[], bool] | None = None) -> None:
        """Serve until ``state.running`` is cleared (signal handler) or ``stop()`` returns True."""
        self.state.statustext(SEV_INFO, "ArduSub V4.5.7 (selfosc-sim)")
        self.state.statustext(SEV_INFO, f"Frame: VECTORED, profile {self.state.profile.name}")
        self.telemetry.send_heartbeat()
        self.telemetry.next_heartbeat_us = 1_000_000
        self.reanchor()
        speed = self.state.opt.speedup * 1e6  # vehicle µs per wall second
        while self.state.running and not (stop is not None and stop()):
            self.dispatch.poll(0.0)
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
                    self.dispatch.poll(min(0.05, self.state.opt.lockstep_fallback_s - (now - self.frame_wall)))
                    continue
                self._advance_lockstep()
                continue
            if self.paused:
                if not self.rc.override_active() and not self.rc_input.has_pending():
                    self.dispatch.poll(0.05)
                    continue
                self.paused = False
                self.reanchor()
            if self.state.opt.lockstep and self.lockstep.engaged():
                self._lockstep_active = True
                if self.state.opt.lockstep_window > 1 and self.telemetry.frame_interval_us > 0:
                    self._windowed_lockstep(now, speed)
                else:
                    self._advance_lockstep()
                continue
            if self._lockstep_active:
                self._lockstep_active = False
                self.lockstep.reset()
                self.reanchor()
            target_us = self.veh_anchor_us + (now - self.wall_anchor) * speed
            if target_us - self.state.t_us > 0.25 * speed:
                log.info(
                    "pacing fell %.3f s (wall) behind at t=%.3f s; re-anchored",
                    (target_us - self.state.t_us) / speed,
                    self.state.t_us / 1e6,
                )
                self.state.stats.add("overruns")
                self.reanchor()
                target_us = self.state.t_us + self.state.dt_us
            n = 0
            while self.state.t_us + self.state.dt_us <= target_us and n < 64:
                self._step()
                n += 1
                if self.state.opt.lockstep and self.lockstep.engaged():
                    break
            if n == 64 or (self.state.opt.lockstep and self.lockstep.engaged()):
                continue
            # sleep until the next step is due (or a packet arrives)
            wait = (self.state.t_us + self.state.dt_us - self.veh_anchor_us) / speed - (
                time.monotonic() - self.wall_anchor
            )
            if wait > 0:
                self.dispatch.poll(min(wait, 0.05))

    def _step_to_frame(self) -> None:
        """Physics steps up to and including the next frame (or one step if nothing is streamed)."""
        for _ in range(100000):
            if self._step():
                break
            if self.telemetry.frame_interval_us == 0:
                break

    def _advance_lockstep(self) -> None:
        """Strict lock-step: step to the next frame, emit it, then wait for the GCS's reply (if an override is
        active)."""
        self._step_to_frame()
        if self.lockstep.engaged():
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
            if self.lockstep.engaged():
                self.lockstep.outstanding.append(time.monotonic())
            return
        waits = [0.05]
        if window_open:
            waits.append((self.telemetry.next_frame_us - target_us) / speed)
        if self.lockstep.outstanding:
            waits.append(fallback - (now - self.lockstep.outstanding[0]))
        self.dispatch.poll(max(0.0, min(waits)))

    def _fallback(self) -> None:
        """A lock-step frame went unanswered for the fallback time: count it, say so once."""
        self.state.stats.add("lockstep_fallbacks")
        if not self.fallback_reported:
            self.fallback_reported = True
            self.state.statustext(SEV_WARNING, "Lockstep: no override reply, wall-clock fallback")
