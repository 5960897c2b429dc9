"""ArduSub-like depth hold for ``--autopilot ardusub`` (the module docstring of :mod:`sim.ardusub_control`
describes the cascade and its simplifications)."""

from __future__ import annotations

import math
from collections.abc import Mapping

from sim.ardusub_common import Pid, lp_alpha, param, sqrt_controller

#: Conversion of ≤ 4.6 (cm) depth parameters to master (m) units: (4.6 name, master name, factor).
DEPTH_46_TO_47: tuple[tuple[str, str, float], ...] = (
    ("PSC_POSZ_P", "PSC_D_POS_P", 1.0),
    ("PSC_VELZ_P", "PSC_D_VEL_P", 1.0),
    ("PSC_VELZ_I", "PSC_D_VEL_I", 1.0),
    ("PSC_VELZ_D", "PSC_D_VEL_D", 1.0),
    ("PSC_VELZ_FF", "PSC_D_VEL_FF", 1.0),
    ("PSC_VELZ_IMAX", "PSC_D_VEL_IMAX", 0.01),
    ("PSC_VELZ_FLTE", "PSC_D_VEL_FLTE", 1.0),
    ("PSC_VELZ_FLTD", "PSC_D_VEL_FLTD", 1.0),
    ("PSC_ACCZ_P", "PSC_D_ACC_P", 0.1),
    ("PSC_ACCZ_I", "PSC_D_ACC_I", 0.1),
    ("PSC_ACCZ_D", "PSC_D_ACC_D", 0.1),
    ("PSC_ACCZ_IMAX", "PSC_D_ACC_IMAX", 0.001),
    ("PSC_ACCZ_FLTT", "PSC_D_ACC_FLTT", 1.0),
    ("PSC_ACCZ_FLTE", "PSC_D_ACC_FLTE", 1.0),
    ("PSC_ACCZ_FLTD", "PSC_D_ACC_FLTD", 1.0),
    ("PSC_JERK_Z", "PSC_D_JERK", 0.01),
)



class ArduSubDepthHold:
    """Depth hold: position sqrt_controller → velocity PID_Basic → acceleration PID → throttle_bi."""

    def __init__(self, axis: str, wrap: bool, params: Mapping[str, float]) -> None:
        self.axis = axis
        self.wrap = wrap
        self.engaged = False
        self.target = 0.0  # height (−depth) target [m]
        self.vel_pid = Pid()
        self.acc_pid = Pid()
        self._accel = 0.0
        self._climb_last: float | None = None
        self._limited = False
        self.configure(params)

    @staticmethod
    def metre_params(params: Mapping[str, float]) -> dict[str, float]:
        """The depth parameters in master (m) names and units, whichever era ``params`` uses."""
        out: dict[str, float] = {}
        for old, new, factor in DEPTH_46_TO_47:
            if new in params:
                out[new] = float(params[new])
            elif old in params:
                out[new] = float(params[old]) * factor
        return out

    def configure(self, params: Mapping[str, float]) -> None:
        m = self.metre_params(params)
        self.pos_p = m.get("PSC_D_POS_P", 3.0)
        self.accel_max = param(params, "PILOT_ACCEL_Z", 100.0) / 100.0
        up = param(params, "PILOT_SPEED_UP", 100.0) / 100.0
        dn = param(params, "PILOT_SPEED_DN", 0.0) / 100.0
        self.speed_up = up if up > 0.0 else math.inf
        self.speed_dn = dn if dn > 0.0 else self.speed_up
        self.vel_pid.set_gains(m.get("PSC_D_VEL_P", 8.0), m.get("PSC_D_VEL_I", 0.0), m.get("PSC_D_VEL_D", 0.0),
                               m.get("PSC_D_VEL_FF", 0.0), m.get("PSC_D_VEL_IMAX", 10.0), 0.0,
                               m.get("PSC_D_VEL_FLTE", 5.0), m.get("PSC_D_VEL_FLTD", 5.0))  # fmt: skip
        # acc_pid gets no FLTE: it is applied to the measured acceleration
        self.acc_pid.set_gains(m.get("PSC_D_ACC_P", 0.05), m.get("PSC_D_ACC_I", 0.01), m.get("PSC_D_ACC_D", 0.0),
                               0.0, m.get("PSC_D_ACC_IMAX", 0.1), m.get("PSC_D_ACC_FLTT", 0.0),
                               0.0, m.get("PSC_D_ACC_FLTD", 0.0))  # fmt: skip
        self.acc_flte = m.get("PSC_D_ACC_FLTE", 20.0)

    def engage(self, x: float, rate: float, u_prev: float) -> None:
        """Hold the current height; the acceleration integrator takes the last throttle (init_z_controller)."""
        self.engaged = True
        self.target = x
        self.vel_pid.reset(0.0)
        self.acc_pid.reset(u_prev / 2.0)
        self._accel = 0.0
        self._climb_last = rate
        self._limited = False

    def disengage(self) -> None:
        self.engaged = False

    def set_target(self, x_ref: float) -> None:
        self.target = x_ref

    def update(self, x: float, rate: float, dt_s: float) -> float:
        if self._climb_last is not None and dt_s > 0.0:
            raw = (rate - self._climb_last) / dt_s
            self._accel += lp_alpha(self.acc_flte, dt_s) * (raw - self._accel)
        self._climb_last = rate
        vel = sqrt_controller(self.target - x, self.pos_p, self.accel_max, dt_s)
        vel = max(-self.speed_dn, min(self.speed_up, vel))
        acc = self.vel_pid.update(vel, rate, dt_s, self._limited)
        throttle = 0.5 + self.acc_pid.update(acc, self._accel, dt_s, self._limited)
        u = 2.0 * (throttle - 0.5)
        self._limited = abs(u) >= 1.0
        if u != u:
            return 0.0
        return 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)


