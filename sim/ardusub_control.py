"""ArduSub-like hold cascades for ``--autopilot ardusub`` (shared/reference/ardusub-mavlink.md §6, §7).

Heading (STABILIZE, ALT_HOLD), after AC_AttitudeControl::input_euler_angle_roll_pitch_yaw and
attitude_controller_run_quat:

1. target shaping (ATC_RATE_FF_ENAB = 1): the shaped target rate is ``sqrt_controller(desired − target,
   1/ATC_INPUT_TC, ATC_ACCEL_Y_MAX)``, limited to the slew rate min(ATC_RATE_Y_MAX, ATC_SLEW_YAW/100) and
   changed by at most ATC_ACCEL_Y_MAX·dt per step; the target integrates it. With ATC_RATE_FF_ENAB = 0 the
   target moves to the desired heading at the slew rate and no rate is fed forward.
2. angle loop: rate demand = shaped rate + ``sqrt_controller(target − ψ, ATC_ANG_YAW_P, a_max)`` with
   a_max = clamp(ATC_ACCEL_Y_MAX/2, 10, 120) °/s², limited to ATC_RATE_Y_MAX.
3. rate PID (AC_PID): u = P·e + I + D·ė + FF·target, integrator clamped to ±ATC_RAT_YAW_IMAX and frozen while
   the output saturates in the error's direction; target/error/derivative low-passes at FLTT/FLTE/FLTD.

Depth (ALT_HOLD), after AC_PosControl's z cascade, metre units inside (the ≤ 4.6 cm-era parameters are
converted: ACCZ_P/I/D × 0.1, ACCZ_IMAX × 0.001, VELZ_IMAX × 0.01):

1. velocity demand = ``sqrt_controller(target − z, PSC_POSZ_P, PILOT_ACCEL_Z)`` limited to PILOT_SPEED_UP/DN;
2. acceleration demand = PID_Basic(VELZ_P, VELZ_I, VELZ_D, IMAX; error low-pass FLTE);
3. throttle = 0.5 + PID(ACCZ_P/I/D) on (demand − measured acceleration), the measured acceleration being the
   climb rate differentiated and low-passed at ACCZ_FLTE; u = throttle_bi = 2·(throttle − 0.5), saturated ±1.

Targets: SET_ATTITUDE_TARGET yaw sets the desired heading (shaped as above); SET_POSITION_TARGET_GLOBAL_INT in
ALT_HOLD sets the depth target directly (no kinematic shaping, as the reference describes), engagement is
bumpless (the integrator takes the last command).

Simplifications (documented, sim/README.md): single-pole low-passes instead of ArduPilot's filter classes; no
notch filters, slew-rate limiter (SMAX), PD max, D feed-forward or I-term leak; no velocity/acceleration
feed-forward from a kinematic depth path (PSC_JERK_Z, PILOT_ACCEL_Z shaping of stick climb rates are not
modelled: the stick is passed through when not centred, as in the I-PD mode); the loop runs at the physics
rate; MOT_THST_HOVER is 0.5; the surface throttle limit (SURFACE_MAX_THR) is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from sim.physics import wrap_pi

DEG = math.pi / 180.0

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


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """ArduPilot's sqrt_controller (AP_Math/control.cpp): P·error near zero, √(2·a·(|e| − a/(2P²))) beyond
    a/P², never more than |error|/dt."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error) if error else 0.0
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear_dist / 2.0))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        rate = max(-lim, min(lim, rate))
    return rate


def _lp_alpha(cutoff_hz: float, dt: float) -> float:
    """Single-pole low-pass coefficient (1 = no filter)."""
    if cutoff_hz <= 0.0 or dt <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


class Pid:
    """AC_PID-like: filtered target/error/derivative, integrator clamped to ±IMAX, frozen when limited."""

    def __init__(self) -> None:
        self.p = self.i = self.d = self.ff = 0.0
        self.imax = 0.0
        self.fltt = self.flte = self.fltd = 0.0
        self.integrator = 0.0
        self._target = 0.0
        self._error = 0.0
        self._deriv = 0.0
        self._reset = True

    def set_gains(
        self, p: float, i: float, d: float, ff: float, imax: float, fltt: float, flte: float, fltd: float
    ) -> None:
        self.p, self.i, self.d, self.ff, self.imax = p, i, d, ff, abs(imax)
        self.fltt, self.flte, self.fltd = fltt, flte, fltd
        self.integrator = max(-self.imax, min(self.imax, self.integrator))

    def reset(self, integrator: float = 0.0) -> None:
        self.integrator = max(-self.imax, min(self.imax, integrator))
        self._reset = True

    def update(self, target: float, measurement: float, dt: float, limit: bool = False) -> float:
        """Output for this step; ``limit`` (the actuator saturated last step) freezes integration outwards."""
        if self._reset:
            self._reset = False
            self._target = target
            self._error = target - measurement
            self._deriv = 0.0
        else:
            self._target += _lp_alpha(self.fltt, dt) * (target - self._target)
            error = self._target - measurement
            prev = self._error
            self._error += _lp_alpha(self.flte, dt) * (error - self._error)
            if dt > 0.0:
                self._deriv += _lp_alpha(self.fltd, dt) * ((self._error - prev) / dt - self._deriv)
        if self.i != 0.0 and dt > 0.0:
            step = self._error * self.i * dt
            if not limit or (self.integrator > 0.0) != (step > 0.0):
                self.integrator = max(-self.imax, min(self.imax, self.integrator + step))
        else:
            self.integrator = max(-self.imax, min(self.imax, self.integrator)) if self.i != 0.0 else 0.0
        return self.p * self._error + self.integrator + self.d * self._deriv + self.ff * self._target


def _get(params: Mapping[str, float], name: str, default: float) -> float:
    value = params.get(name, default)
    return float(value) if math.isfinite(value) else default


class ArduSubYawHold:
    """Heading hold: input shaping, angle sqrt_controller, rate PID (see module docstring)."""

    def __init__(self, axis: str, wrap: bool, params: Mapping[str, float]) -> None:
        self.axis = axis
        self.wrap = wrap
        self.engaged = False
        self.target = 0.0  # desired heading (what the GCS set) [rad]
        self.shaped = 0.0  # attitude target [rad]
        self.shaped_rate = 0.0  # target rate fed forward [rad/s]
        self.pid = Pid()
        self._limited = False
        self.configure(params)

    def configure(self, params: Mapping[str, float]) -> None:
        self.ang_p = _get(params, "ATC_ANG_YAW_P", 6.0)
        self.input_tc = _get(params, "ATC_INPUT_TC", 0.15)
        self.accel_max = _get(params, "ATC_ACCEL_Y_MAX", 110000.0) / 100.0 * DEG  # cdeg/s² → rad/s²
        rate_max = _get(params, "ATC_RATE_Y_MAX", 180.0) * DEG
        self.rate_max = rate_max if rate_max > 0.0 else math.inf
        slew = _get(params, "ATC_SLEW_YAW", 6000.0) / 100.0 * DEG
        self.slew = min(self.rate_max, slew) if slew > 0.0 else self.rate_max
        self.ff_enabled = _get(params, "ATC_RATE_FF_ENAB", 1.0) != 0.0
        self.pid.set_gains(_get(params, "ATC_RAT_YAW_P", 0.18), _get(params, "ATC_RAT_YAW_I", 0.018),
                           _get(params, "ATC_RAT_YAW_D", 0.0), _get(params, "ATC_RAT_YAW_FF", 0.0),
                           _get(params, "ATC_RAT_YAW_IMAX", 0.222), _get(params, "ATC_RAT_YAW_FLTT", 5.0),
                           _get(params, "ATC_RAT_YAW_FLTE", 0.0), _get(params, "ATC_RAT_YAW_FLTD", 5.0))  # fmt: skip

    def engage(self, x: float, rate: float, u_prev: float) -> None:
        self.engaged = True
        self.target = self.shaped = wrap_pi(x)
        self.shaped_rate = 0.0
        self.pid.reset(u_prev)
        self._limited = False

    def disengage(self) -> None:
        self.engaged = False

    def set_target(self, x_ref: float) -> None:
        self.target = wrap_pi(x_ref)

    def _shape(self, dt: float) -> None:
        err = wrap_pi(self.target - self.shaped)
        if self.ff_enabled:
            desired = sqrt_controller(err, 1.0 / max(self.input_tc, 0.01), self.accel_max, dt)
            desired = max(-self.slew, min(self.slew, desired))
            dv = self.accel_max * dt
            self.shaped_rate += max(-dv, min(dv, desired - self.shaped_rate))
            self.shaped = wrap_pi(self.shaped + self.shaped_rate * dt)
        else:
            step = self.slew * dt
            self.shaped = wrap_pi(self.shaped + max(-step, min(step, err)))
            self.shaped_rate = 0.0

    def update(self, x: float, rate: float, dt_s: float) -> float:
        self._shape(dt_s)
        a_max = min(max(self.accel_max / 2.0, 10.0 * DEG), 120.0 * DEG)
        e = wrap_pi(self.shaped - x)
        demand = self.shaped_rate + sqrt_controller(e, self.ang_p, a_max, dt_s)
        demand = max(-self.rate_max, min(self.rate_max, demand))
        u = self.pid.update(demand, rate, dt_s, self._limited)
        self._limited = abs(u) >= 1.0
        if u != u:
            return 0.0
        return 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)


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
        self.accel_max = _get(params, "PILOT_ACCEL_Z", 100.0) / 100.0
        up = _get(params, "PILOT_SPEED_UP", 100.0) / 100.0
        dn = _get(params, "PILOT_SPEED_DN", 0.0) / 100.0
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
            self._accel += _lp_alpha(self.acc_flte, dt_s) * (raw - self._accel)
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


def ardusub_hold(axis: str, wrap: bool, params: Mapping[str, float]) -> ArduSubYawHold | ArduSubDepthHold:
    """Hold factory for ``--autopilot ardusub``: heading for axis ``YAW``, depth otherwise."""
    if axis == "YAW":
        return ArduSubYawHold(axis, wrap, params)
    return ArduSubDepthHold(axis, wrap, params)
