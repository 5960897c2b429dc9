"""RC input over MAVLink: RC_CHANNELS_OVERRIDE and MANUAL_CONTROL from the GCS, applied to the RC channels.

Only the GCS system id (SYSID_MYGCS) may override; each accepted message is GCS contact for the failsafe and,
in lock-step, the reply to a frame (:class:`sim.endpoint.clock.LockstepReplies`). ``--command-latency-s`` holds
overrides back by that much vehicle time.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

from sim.endpoint.clock import LockstepReplies
from sim.endpoint.failsafe import GcsFailsafe
from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.state import VehicleState


class RcInput:
    """The two pilot-input messages, the overrides held back by the uplink delay and those deferred a step."""

    def __init__(self, state: VehicleState, rc: RcChannels, lockstep: LockstepReplies, failsafe: GcsFailsafe) -> None:
        self.state = state
        self.rc = rc
        self.lockstep = lockstep
        self.failsafe = failsafe
        self._pending_overrides: deque[tuple[int, Any]] = deque()
        self._deferred: list[Any] = []  # overrides of a second GCS in lock-step, applied at the next step
        self.release_pending = False
        """An override releasing every channel is held back: lock-step must not wait for replies to it."""

    def on_RC_CHANNELS_OVERRIDE(self, msg: Any, src: int) -> None:
        if not self._pilot_input(msg, src, msg.target_system, (0, self.state.mav.srcSystem), "rc_override"):
            return
        latency_s = self.state.opt.command_latency_s
        if latency_s > 0.0:
            self._pending_overrides.append((self.state.t_us + round(latency_s * 1e6), msg))
            # a GCS that released its channels sends no more replies: lock-step must not wait for them
            self.release_pending = all(getattr(msg, f"chan{ch}_raw", 0) in (0, 65535) for ch in range(1, 9))
            self.lockstep.in_flight = not self.release_pending and not self._overrides_ignored()
            return
        self._apply_override(msg)

    def on_MANUAL_CONTROL(self, msg: Any, src: int) -> None:
        if self._pilot_input(msg, src, msg.target, (self.state.mav.srcSystem,), "manual_control"):
            self._apply_manual(msg)

    def _pilot_input(self, msg: Any, src: int, target: int, targets: tuple[int, ...], counter: str) -> bool:
        """What both pilot-input messages must pass: from the GCS system id, for one of ``targets``; then the
        GCS was heard from, and the message is deferred (False) or answers a lock-step frame (True: apply it)."""
        if src != self.state.gcs_sysid:
            self.state.stats.add("wrong_sysid")
            return False
        if target not in targets:
            self.state.stats.add("wrong_target")
            return False
        self.failsafe.heard()
        self.state.stats.add(counter)
        if self._defer(msg):
            return False
        self.lockstep.reply()
        return True

    def _defer(self, msg: Any) -> bool:
        """In lock-step, hold back an override of a GCS other than the one answering frames until the next
        physics step, so that it acts (and shows in RC_CHANNELS) in the next frame. Without this the lock-step
        GCS's reply, which arrives in the same instant of vehicle time, would always overwrite it: two GCSs with
        the same system id both drive the channels, the last writer per channel winning, as on a vehicle."""
        if not self.lockstep.defers_sender():
            return False
        self._deferred.append(msg)
        self.state.stats.add("overrides_deferred")
        return True

    def has_pending(self) -> bool:
        """Overrides are held back by ``command_latency_s``."""
        return bool(self._pending_overrides)

    def apply_deferred(self) -> None:
        """At the start of a physics step: the overrides deferred by :meth:`_defer`, in arrival order."""
        if self._deferred:
            for msg in self._deferred:
                if msg.get_type() == "MANUAL_CONTROL":
                    self._apply_manual(msg)
                else:
                    self._apply_override(msg)
            self._deferred.clear()

    def apply_due_overrides(self) -> None:
        """Overrides held back by ``command_latency_s`` whose time has come, oldest first."""
        if not self._pending_overrides:
            return
        while self._pending_overrides and self._pending_overrides[0][0] <= self.state.t_us:
            self._apply_override(self._pending_overrides.popleft()[1])
        if not self._pending_overrides:
            self.release_pending = False
            self.lockstep.in_flight = False

    def _overrides_ignored(self) -> bool:
        """RC_OVERRIDE_TIME 0 or RC_OPTIONS bit 1: the vehicle ignores MAVLink overrides."""
        params = self.state.params
        return params["RC_OVERRIDE_TIME"] == 0.0 or bool(params.get_int("RC_OPTIONS") & 2)

    def _apply_override(self, msg: Any) -> None:
        """ArduSub's RC_CHANNELS_OVERRIDE rules: 65535 keep, 0 release (ch 1–8), out-of-range values ignored."""
        if self._overrides_ignored():
            return
        wall = time.monotonic()
        for ch in range(1, 19):
            v = getattr(msg, f"chan{ch}_raw", 0)
            if ch <= 8:
                if v == 65535:
                    continue
                if v == 0:
                    self.rc.release(ch)
                    continue
            else:
                if v in (0, 65535):
                    continue
                if v == 65534:
                    self.rc.release(ch)
                    continue
            if not 800 <= v <= 2200:
                self.state.stats.add("bad_values")
                continue
            self.rc.set_override(ch, v, wall)

    def _apply_manual(self, msg: Any) -> None:
        """ArduSub's transform_manual_control_to_rc_override (joystick.cpp): fixed channels 1–6 (not RCMAP),
        pilot gain g on x, y, r and the throttle, camera/lights/video channels 7–11 at their resting values."""
        if self._overrides_ignored():
            return
        params = self.state.params
        g = min(1.0, max(0.1, params["JS_GAIN_DEFAULT"]))

        def clamp(v: float) -> int:
            return int(max(1100, min(1900, round(v))))

        x, y, z, r = (max(-1000, min(1000, v)) for v in (msg.x, msg.y, msg.z, msg.r))
        z = max(0, z)
        wall = time.monotonic()
        vals = {
            1: clamp(1500 + getattr(msg, "s", 0)),  # pitch
            2: clamp(1500 + getattr(msg, "t", 0)),  # roll
            3: clamp(1500 + 0.8 * g * params["JS_THR_GAIN"] * (z - 500)),  # throttle
            4: clamp(1500 + 0.4 * g * r),  # yaw
            5: clamp(1500 + 0.4 * g * x),  # forward
            6: clamp(1500 + 0.4 * g * y),  # lateral
            7: 1500, 8: 1500,  # camera pan / tilt at rest
            9: 1100, 10: 1100, 11: 1100,  # lights 1, 2 at RC9/10_MIN, video switch
        }  # fmt: skip
        for ch, v in vals.items():
            self.rc.set_override(ch, v, wall)
