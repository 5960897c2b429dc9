"""Vehicle time: real-time pacing (wall clock × ``speedup``) or lock-step with the GCS's RC overrides.

See contracts.md and sim/README.md, "Lock-step": while an override is active, every telemetry frame waits for
the GCS's next override (strict), or up to ``lockstep_window`` frames may be unanswered at once (window).
"""

from __future__ import annotations

import time
from collections import deque

from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.state import VehicleState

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

    def defers_sender(self) -> bool:
        """In lock-step with an override active, the sender of this datagram is not the clock peer: its pilot
        input waits for the next physics step (unless the clock peer went quiet, then the sender takes over)."""
        addr = self.state.sender
        if not (self.state.opt.lockstep and self.rc.override_active()) or self.clock_peer in (None, addr):
            return False
        if time.monotonic() - self._clock_wall > CLOCK_SILENT_S:  # the lock-step GCS went quiet: hand over
            self.clock_peer = addr
            return False
        return True

    def reply(self) -> None:
        """An override or MANUAL_CONTROL of the lock-step GCS: it answers the frame waited for (strict) or the
        oldest unanswered frame (window)."""
        if self.clock_peer is None or not self.rc.override_active():
            self.clock_peer = self.state.sender
        self._clock_wall = time.monotonic()
        self.reply_received = True
        if self.outstanding:
            self.outstanding.popleft()
