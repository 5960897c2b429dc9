"""Onboard flight control: what thrust the vehicle asks of its thrusters each physics step, from the sticks
and, in the hold modes, from the heading and depth holds (:data:`sim.control.AUTOPILOTS`)."""

from __future__ import annotations

from sim.control import AUTOPILOTS, AxisHold
from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.state import HEADING_HOLD_MODES, MODE_ALT_HOLD, MODE_SURFACE, VehicleState


class FlightControl:
    """The heading and depth holds and the stick pass-through; writes ``state.u_yaw`` and ``state.u_heave``."""

    def __init__(self, state: VehicleState, rc: RcChannels) -> None:
        self.state = state
        self.rc = rc
        options, params = state.opt, state.params
        factory = AUTOPILOTS[options.autopilot]
        self.yaw_hold: AxisHold = factory("YAW", True, params.values)
        self.z_hold: AxisHold = factory("Z", False, params.values)
        self._hold_kind = options.autopilot
        self.yaw_centered_us = 0  # vehicle time since when the yaw stick is centred
        self.z_centered_us = 0

    def configure(self) -> None:
        """Hold gains from the parameters; IPD_ENABLE 0 swaps in the ArduSub cascade (docs/contracts.md)."""
        p = self.state.params
        self.yaw_hold.configure(p.values)
        self.z_hold.configure(p.values)
        kind = "ardusub" if "IPD_ENABLE" in p and p.get_int("IPD_ENABLE") == 0 else self.state.opt.autopilot
        if kind != self._hold_kind:  # IPD_ENABLE 0: the ArduSub cascade (docs/contracts.md)
            self._hold_kind = kind
            self.yaw_hold = AUTOPILOTS[kind]("YAW", True, p.values)
            self.z_hold = AUTOPILOTS[kind]("Z", False, p.values)

    def disengage(self) -> None:
        self.yaw_hold.disengage()
        self.z_hold.disengage()

    def restart_holds(self) -> None:
        """After a mode change: holds off, and on again at once where the stick is centred."""
        self.disengage()
        self.yaw_centered_us = self.z_centered_us = self.state.t_us - 10**9  # engage at once if centred

    def update(self, dt_s: float) -> None:
        """The thrust demands ``u_yaw``, ``u_heave`` (±1) for this physics step: the sticks, or a hold where the
        mode holds heading (STABILIZE, ALT_HOLD, SURFACE) or depth (ALT_HOLD) and the stick is centred."""
        if not self.state.armed:
            self.state.u_yaw = self.state.u_heave = 0.0
            return
        stick_yaw, stick_z, yaw_centred, thr_centred = self.rc.sticks()
        mode = self.state.mode
        if mode not in HEADING_HOLD_MODES:
            self.state.u_yaw, self.state.u_heave = (0.0, 0.0) if mode == 20 else (stick_yaw, stick_z)
            return
        m = self.state.plant.measure()
        # heading: hold when the stick has been centred for 250 ms, else pass the stick through
        if yaw_centred:
            if not self.yaw_hold.engaged and self.state.t_us - self.yaw_centered_us >= 250_000:
                self.yaw_hold.engage(m.heading_rad, m.yaw_rate_rad_s, self.state.u_yaw)
        else:
            self.yaw_hold.disengage()
            self.yaw_centered_us = self.state.t_us
        self.state.u_yaw = (
            self.yaw_hold.update(m.heading_rad, m.yaw_rate_rad_s, dt_s) if self.yaw_hold.engaged else stick_yaw
        )
        if mode == MODE_ALT_HOLD:
            if thr_centred:
                if not self.z_hold.engaged and self.state.t_us - self.z_centered_us >= 250_000:
                    self.z_hold.engage(-m.depth_m, m.climb_m_s, self.state.u_heave)
            else:
                self.z_hold.disengage()
                self.z_centered_us = self.state.t_us
            self.state.u_heave = self.z_hold.update(-m.depth_m, m.climb_m_s, dt_s) if self.z_hold.engaged else stick_z
        elif mode == MODE_SURFACE:
            self.state.u_heave = 0.5 if self.state.plant.depth_m > 0.05 else 0.0
        else:
            self.state.u_heave = stick_z
