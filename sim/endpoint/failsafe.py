"""The GCS failsafe (§1.3 of the reference): FS_GCS_ENABLE's action when the GCS has been silent too long."""

from __future__ import annotations

import time
from typing import Any

from sim.endpoint.commands import Commands
from sim.endpoint.state import MODE_ALT_HOLD, MODE_SURFACE, SEV_CRITICAL, VehicleState


class GcsFailsafe:
    """When the GCS (SYSID_MYGCS) was last heard from, and the failsafe it triggers; sets ``state.failsafe``."""

    def __init__(self, state: VehicleState, commands: Commands) -> None:
        self.state = state
        self.commands = commands
        self.gcs_seen = False
        self.gcs_last_us = 0
        self.gcs_last_wall = 0.0
        self.failsafe_text_us = -(10**12)

    def on_HEARTBEAT(self, msg: Any, src: int) -> None:
        if src == self.state.gcs_sysid:
            self.heard()

    def heard(self) -> None:
        """A HEARTBEAT, RC override or MANUAL_CONTROL from the GCS system id: the GCS is there."""
        self.gcs_seen = True
        self.gcs_last_us = self.state.t_us
        self.gcs_last_wall = time.monotonic()

    def tick(self) -> None:
        """~3.3 Hz GCS failsafe (§1.3), both vehicle time and wall time must exceed FS_GCS_TIMEOUT."""
        action = self.state.params.get_int("FS_GCS_ENABLE")
        if not self.gcs_seen or action == 0:
            if self.state.failsafe and action == 0:
                self.state.failsafe = False
            return
        timeout = self.state.params["FS_GCS_TIMEOUT"]
        lost = self.state.t_us - self.gcs_last_us > timeout * 1e6 and time.monotonic() - self.gcs_last_wall > timeout
        if lost:
            if self.state.t_us - self.failsafe_text_us >= 30_000_000:
                self.failsafe_text_us = self.state.t_us
                self.state.statustext(SEV_CRITICAL, f"MYGCS: {self.state.gcs_sysid}, heartbeat lost")
            if not self.state.failsafe:
                self.state.failsafe = True
                self.state.stats.add("gcs_failsafe")
                if self.state.armed and action >= 2:
                    changed = (action == 3 and self.commands.set_mode(MODE_ALT_HOLD)) or (
                        action == 4 and self.commands.set_mode(MODE_SURFACE)
                    )
                    if not changed:
                        self.commands.disarm()
        elif self.state.failsafe:
            self.state.failsafe = False
            self.state.statustext(SEV_CRITICAL, "GCS Failsafe Cleared")
