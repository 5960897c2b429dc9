"""ArduSub-like depth hold for ``--autopilot ardusub`` (the module docstring of :mod:`sim.ardusub_control`
describes the cascade and its simplifications).

Followed from the firmware (ArduPilot 2598e9d4, the build of ../shared/ardusub-sitl-traces):

* ArduSub mode_althold.cpp ``control_depth``: with the stick centred, ``set_pos_target_U_from_climb_rate(0)``
  then ``update_U_controller``; a SET_POSITION_TARGET_GLOBAL_INT moves the Z target in one jump.
* AC_PosControl ``update_U_controller``: position error through AC_P_1D, whose error is clamped to
  ±inv_sqrt_controller(PILOT_SPEED_UP/DN, PSC_POSZ_P, PILOT_ACCEL_Z) — and the *target* is moved to that
  distance from the vehicle (``target = measurement + error``), which cuts steps beyond ≈ 1.11 m short —, then
  sqrt_controller(P, PILOT_ACCEL_Z); velocity AC_PID_Basic; acceleration AC_PID on (target − measured
  acceleration) plus FF·target (``get_ff``), IMAX at least MOT_THST_HOVER·1000, + hover throttle; the
  integrators freeze while the motors report throttle_upper/lower.
* AC_AttitudeControl_Sub ``set_throttle_out(thr, true, POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ = 2)`` and
  AP_MotorsMulticopter ``update_throttle_filter``: the throttle is low-passed at 2 Hz and clamped to 0..1;
  AP_Motors6DOF ``get_throttle_bidirectional`` = 2·(filtered − 0.5), the limit flags set at ±1, the vertical
  thrusters linear in it (servo = 1500 ∓ 400·u).
"""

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
    ("PSC_ACCZ_FF", "PSC_D_ACC_FF", 0.1),
    ("PSC_ACCZ_IMAX", "PSC_D_ACC_IMAX", 0.001),
    ("PSC_ACCZ_FLTT", "PSC_D_ACC_FLTT", 1.0),
    ("PSC_ACCZ_FLTE", "PSC_D_ACC_FLTE", 1.0),
    ("PSC_ACCZ_FLTD", "PSC_D_ACC_FLTD", 1.0),
    ("PSC_JERK_Z", "PSC_D_JERK", 0.01),
)

#: AC_PosControl.h POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ: the motors' throttle low-pass in the depth hold [Hz].
THROTTLE_CUTOFF_HZ = 2.0
#: MOT_THST_HOVER of the recorded firmware (params dump) and ArduSub's default [throttle 0..1].
THROTTLE_HOVER = 0.5
#: PSC_ACCZ_FF of the recorded firmware's defaults (params/ardusub-4.7.0-dev-2598e9d4-vectored-defaults.parm),
#: in metre units (× 0.1); used when the parameter table has no such parameter.
ACC_FF_DEFAULT = 0.075


def inv_sqrt_controller(output: float, p: float, d_max: float) -> float:
    """AP_Math ``inv_sqrt_controller``: the error for which sqrt_controller(error, p, d_max) gives ``output``."""
    if d_max > 0.0 and p == 0.0:
        return output * output / (2.0 * d_max)
    if d_max <= 0.0 and p != 0.0:
        return output / p
    if d_max <= 0.0 and p == 0.0:
        return 0.0
    if abs(output) < d_max / p:  # the linear part of the sqrt controller
        return output / p
    linear_dist = d_max / (p * p)
    stopping = linear_dist / 2.0 + output * output / (2.0 * d_max)
    return stopping if output > 0.0 else -stopping


class ArduSubDepthHold:
    """Depth hold: clamped position error → sqrt_controller → velocity PID_Basic → acceleration PID + FF →
    2 Hz throttle filter → throttle_bi."""

    def __init__(self, axis: str, wrap: bool, params: Mapping[str, float]) -> None:
        self.axis = axis
        self.wrap = wrap
        self.engaged = False
        self.target = 0.0  # height (−depth) target [m], moved by the error clamp like AC_P_1D's
        self.vel_pid = Pid()
        self.acc_pid = Pid()
        self.throttle = THROTTLE_HOVER  # the motors' filtered throttle, 0..1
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
        # AC_P_1D::set_limits(-speed_dn, speed_up, accel_max): the error bounds [m]
        self.err_max = inv_sqrt_controller(self.speed_up, self.pos_p, self.accel_max)
        self.err_min = -inv_sqrt_controller(self.speed_dn, self.pos_p, self.accel_max)
        self.vel_pid.set_gains(m.get("PSC_D_VEL_P", 8.0), m.get("PSC_D_VEL_I", 0.0), m.get("PSC_D_VEL_D", 0.0),
                               m.get("PSC_D_VEL_FF", 0.0), m.get("PSC_D_VEL_IMAX", 10.0), 0.0,
                               m.get("PSC_D_VEL_FLTE", 5.0), m.get("PSC_D_VEL_FLTD", 5.0))  # fmt: skip
        # update_U_controller: "ensure imax is always large enough to overpower hover throttle"
        imax = max(m.get("PSC_D_ACC_IMAX", 0.1), THROTTLE_HOVER)
        self.acc_pid.set_gains(m.get("PSC_D_ACC_P", 0.05), m.get("PSC_D_ACC_I", 0.01), m.get("PSC_D_ACC_D", 0.0),
                               m.get("PSC_D_ACC_FF", ACC_FF_DEFAULT), imax, m.get("PSC_D_ACC_FLTT", 0.0),
                               m.get("PSC_D_ACC_FLTE", 20.0), m.get("PSC_D_ACC_FLTD", 0.0))  # fmt: skip

    def engage(self, x: float, rate: float, u_prev: float) -> None:
        """Hold the current height; the acceleration integrator takes the last throttle (init_U_controller)."""
        self.engaged = True
        self.target = x
        self.vel_pid.reset(0.0)
        self.throttle = min(1.0, max(0.0, THROTTLE_HOVER + u_prev / 2.0))
        self.acc_pid.reset(self.throttle - THROTTLE_HOVER)
        self._climb_last = rate
        self._limited = False

    def disengage(self) -> None:
        self.engaged = False

    def set_target(self, x_ref: float) -> None:
        self.target = x_ref

    def set_attitude_target(self, x_ref: float) -> None:
        """(A depth hold takes no attitude target; present for the AxisHold protocol.)"""
        self.set_target(x_ref)

    def update(self, x: float, rate: float, dt_s: float) -> float:
        accel = 0.0
        if self._climb_last is not None and dt_s > 0.0:
            accel = (rate - self._climb_last) / dt_s  # the IMU's vertical acceleration, from the climb rate
        self._climb_last = rate
        err = self.target - x
        if self.err_min < 0.0 and err < self.err_min:
            err = self.err_min
            self.target = x + err
        elif self.err_max > 0.0 and err > self.err_max:
            err = self.err_max
            self.target = x + err
        vel = sqrt_controller(err, self.pos_p, self.accel_max, dt_s)
        acc = self.vel_pid.update(vel, rate, dt_s, self._limited)
        thr_out = THROTTLE_HOVER + self.acc_pid.update(acc, accel, dt_s, self._limited)
        if thr_out != thr_out:
            return 0.0
        self.throttle += lp_alpha(THROTTLE_CUTOFF_HZ, dt_s) * (thr_out - self.throttle)
        self.throttle = min(1.0, max(0.0, self.throttle))
        u = 2.0 * (self.throttle - 0.5)
        self._limited = abs(u) >= 1.0
        return u
