"""ArduSub's heading and depth hold, one loop period at a time, for many gain sets at once (arrays, one element per
set); :mod:`selfosc_mav.design.ardusub_cascade` runs them. Read from the firmware (ArduPilot master):

Heading (AC_AttitudeControl ``input_euler_angle_roll_pitch_yaw`` → ``attitude_controller_run_quat`` →
AC_AttitudeControl_Sub ``rate_controller_run``):

1. input shaping (``input_shaping_angle``): desired rate = sqrt_controller(target − shaped, 1/max(TC, 0.01),
   ATC_ACCEL_Y_MAX), limited to min(ATC_SLEW_YAW, ATC_RATE_Y_MAX); the shaped rate moves towards it by at most
   ATC_ACCEL_Y_MAX·dt (``input_shaping_ang_vel``), the shaped heading integrates it;
2. angle P (``update_ang_vel_target_from_att_error``): rate demand = shaped rate + sqrt_controller(shaped − ψ,
   ATC_ANG_YAW_P, clamp(ATC_ACCEL_Y_MAX/2, 10, 120 °/s²)), limited to ATC_RATE_Y_MAX;
3. rate PID (AC_PID ``update_all``) on the gyro after INS_GYRO_FILTER's 2-pole low-pass (``get_gyro_latest``): target,
   error and derivative low-passed at FLTT, FLTE, FLTD, integrator ±IMAX. AP_Motors6DOF's mixers never set
   ``limit.yaw``, so the integrator is not frozen when the thrusters saturate.

Depth (ArduSub mode_althold.cpp ``control_depth`` with the stick centred → AC_PosControl ``update_U_controller``):

1. AC_P_1D: the position error is clamped to ±inv_sqrt_controller(PILOT_SPEED_DN/UP, PSC_POSZ_P, PILOT_ACCEL_Z) and
   the target moved with it (``_pos_target = measurement + error``), then velocity demand = sqrt_controller(error,
   PSC_POSZ_P, PILOT_ACCEL_Z);
2. velocity AC_PID_Basic: P on the error low-passed at PSC_VELZ_FLTE (VELZ_I/D are 0 and not written);
3. acceleration AC_PID on (demand − measured vertical acceleration), error low-passed at PSC_ACCZ_FLTE, plus
   PSC_ACCZ_FF·demand, + MOT_THST_HOVER; IMAX at least the hover throttle; both integrators frozen outwards while
   the motors report a throttle limit;
4. ``set_throttle_out(…, POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ)``: AP_MotorsMulticopter low-passes the throttle at
   2 Hz and clamps it to 0..1; AP_Motors6DOF's vertical thrusters get u = 2·(throttle − 0.5), linear in PWM.

Units: 4.7 (metre) gains; the acceleration PID outputs throttle (0..1), u = 2·throttle in command units.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel

if TYPE_CHECKING:  # a runtime import would be circular
    from selfosc_mav.design.ardusub_cascade import FirmwareSettings

__all__ = ["DepthLoop", "SqrtController", "YawLoop", "drift_speed", "inv_sqrt_controller"]

FloatArray = NDArray[np.float64]
DEG = math.pi / 180.0


class SqrtController:
    """AP_Math ``sqrt_controller`` with fixed gains: p·e while |e| ≤ limit/p², then
    sign(e)·√(2·limit·(|e| − limit/(2p²))); never more than |e|/dt (elementwise; limit > 0; p = 0: the root)."""

    def __init__(self, p: FloatArray, limit: float, dt: float) -> None:
        self.p = np.asarray(p, dtype=float)
        self.knee = np.where(self.p > 0.0, limit / np.where(self.p > 0.0, self.p, 1.0) ** 2, 0.0)
        self.half_knee = 0.5 * self.knee
        self.two_limit = 2.0 * limit
        self.inv_dt = 1.0 / dt

    def __call__(self, error: FloatArray) -> FloatArray:
        mag = np.abs(error)
        root = np.sqrt(self.two_limit * np.maximum(mag - self.half_knee, 0.0))
        out = np.minimum(np.where(mag <= self.knee, self.p * mag, root), mag * self.inv_dt)
        return np.copysign(out, error)


def inv_sqrt_controller(output: FloatArray | float, p: FloatArray | float, limit: float) -> FloatArray:
    """AP_Math ``inv_sqrt_controller`` (control.cpp), elementwise: the error for which sqrt_controller gives
    ``output``: output/p in its linear part, ±(limit/(2p²) + output²/(2 limit)) beyond it; with its edge cases
    (p = 0: output²/(2 limit); limit ≤ 0: output/p, or 0 when p = 0 too)."""
    out, gain = np.asarray(output, dtype=np.float64), np.asarray(p, dtype=np.float64)
    nonzero = gain != 0.0
    safe = np.where(nonzero, gain, 1.0)
    if limit <= 0.0:
        return np.asarray(np.where(nonzero, out / safe, 0.0), dtype=np.float64)
    linear = nonzero & (np.abs(out) < limit / safe)
    beyond = np.where(nonzero, np.sign(out) * (limit / (2.0 * safe * safe) + out * out / (2.0 * limit)),
                      out * out / (2.0 * limit))  # fmt: skip
    return np.asarray(np.where(linear, out / safe, beyond), dtype=np.float64)


def low_pass(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass factor dt/(dt + 1/(2π f)) of ArduPilot's filters (1: no filter for f ≤ 0)."""
    return 1.0 if cutoff_hz <= 0.0 else dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


class _Biquad:
    """LowPassFilter2p (DigitalBiquadFilter): 2-pole Butterworth at ``cutoff_hz`` for the sample period ``dt``,
    starting at rest on 0 (a cutoff at or above Nyquist passes the input)."""

    def __init__(self, cutoff_hz: float, dt: float, n: int) -> None:
        self.on = cutoff_hz > 0.0 and cutoff_hz < 0.5 / dt
        ohm = math.tan(math.pi * cutoff_hz * dt) if self.on else 0.0
        c = 1.0 + math.sqrt(2.0) * ohm + ohm * ohm
        self.b = (ohm * ohm / c, 2.0 * ohm * ohm / c, ohm * ohm / c)
        self.a = (2.0 * (ohm * ohm - 1.0) / c, (1.0 - math.sqrt(2.0) * ohm + ohm * ohm) / c)
        self.z1 = np.zeros(n)
        self.z2 = np.zeros(n)

    def __call__(self, x: FloatArray) -> FloatArray:
        if not self.on:
            return x
        w = x - self.a[0] * self.z1 - self.a[1] * self.z2
        y = self.b[0] * w + self.b[1] * self.z1 + self.b[2] * self.z2
        self.z1, self.z2 = w, self.z1
        return y


def _clip(x: FloatArray, bound: FloatArray | float) -> FloatArray:
    """x limited to ±bound (np.clip's wrapper costs more than the two ufuncs in a 400 Hz loop)."""
    return np.minimum(np.maximum(x, -bound), bound)


def _force(actuator: ThrusterMap, u: FloatArray) -> FloatArray:
    """The static map elementwise: 0 inside the dead band, sign·r·|u|^p beyond (u saturated to ±1)."""
    mag = np.minimum(np.abs(u), 1.0)
    mag = mag if actuator.exponent == 1.0 else mag**actuator.exponent
    f = np.where(u < 0.0, -actuator.reverse_ratio * mag, mag)
    return np.where(np.abs(u) <= actuator.dead_band, 0.0, f) if actuator.dead_band > 0.0 else f


class _Vehicle:
    """The plant's state for every set, advanced by PlantModel's RK4 (its arithmetic is elementwise, so arrays
    pass through) with the map's force held over a loop period behind the map's lag.

    It starts as the verification finds it: released at neutral (no thrust: u = 0 is in the dead band or gives
    f = 0), drifting at the speed where drag balances δ (a buoyant vehicle rises), at height/heading 0.
    """

    def __init__(self, plant: PlantModel, actuator: ThrusterMap, n: int, delay_steps: int = 0) -> None:
        self.plant, self.actuator = plant, actuator
        self.x = np.zeros(n)
        self.v = np.full(n, drift_speed(plant))
        self.f = np.zeros(n)
        # the loop's transport delay as a command delay of whole loop periods (the same loop: the delay's place in
        # it only shifts the step by the delay), from rest at the neutral command
        self.pending: deque[FloatArray] = deque(np.zeros(n) for _ in range(delay_steps))

    def advance(self, u: FloatArray, dt: float) -> None:
        if self.pending:
            self.pending.append(u)
            u = self.pending.popleft()
        force = _force(self.actuator, u)
        # copies: the integrator's ``x += …`` would otherwise change the arrays the loops still hold
        xs, vs, f = self.plant.trajectory(cast(Any, self.x.copy()), cast(Any, self.v.copy()), cast(Any, force), dt, 1,
                                          lag_s=self.actuator.lag_s, lag_output=cast(Any, self.f))  # fmt: skip
        self.x, self.v, self.f = cast(FloatArray, xs[-1]), cast(FloatArray, vs[-1]), cast(FloatArray, f)


def drift_speed(plant: PlantModel) -> float:
    """The steady speed with no thrust: k_x v + k_xx |v| v + δ = 0 (0 without drag or bias)."""
    d = -plant.delta
    if d == 0.0 or (plant.k_quad <= 0.0 and plant.k_lin <= 0.0):
        return 0.0
    if plant.k_quad <= 0.0:
        return d / plant.k_lin
    w = (-plant.k_lin + math.sqrt(plant.k_lin**2 + 4.0 * plant.k_quad * abs(d))) / (2.0 * plant.k_quad)
    return math.copysign(w, d)


class _Loop:
    """What both holds share: the gain arrays (one element per set), the settings, the vehicle, the command."""

    def __init__(self, g: dict[str, FloatArray], plant: PlantModel, actuator: ThrusterMap,
                 settings: FirmwareSettings) -> None:  # fmt: skip
        self.g, self.s = g, settings
        self.n = next(iter(g.values())).size
        self.dt = 1.0 / settings.loop_hz
        self.vehicle = _Vehicle(plant, actuator, self.n, round(settings.loop_delay_s * settings.loop_hz))
        self.u = np.zeros(self.n)  # engaged on the released (neutral) command: bumpless from u = 0

    @property
    def x(self) -> FloatArray:
        """Heading [rad] or height [m, up] from where the hold engaged."""
        return self.vehicle.x


class YawLoop(_Loop):
    """The heading hold (module docstring) holding 0 at rest; :meth:`update` takes the desired heading [rad]."""

    def __init__(self, g: dict[str, FloatArray], plant: PlantModel, actuator: ThrusterMap,
                 settings: FirmwareSettings) -> None:  # fmt: skip
        super().__init__(g, plant, actuator, settings)
        n, dt = self.n, self.dt
        self.gyro = _Biquad(settings.gyro_filter_hz, dt, n)
        self.shaped = np.zeros(n)
        self.shaped_rate = np.zeros(n)
        self.rate_target = np.zeros(n)  # AC_PID's filtered target
        self.error = np.zeros(n)
        self.deriv = np.zeros(n)
        self.integ = np.zeros(n)  # the released command: u = 0
        self.desired = np.zeros(n)  # the heading the hold engaged on
        self.angle_limit = min(max(settings.accel_yaw_max / 2.0, 10.0 * DEG), 120.0 * DEG)
        self.slew = min(settings.slew_yaw, settings.rate_yaw_max) if settings.slew_yaw > 0 else settings.rate_yaw_max
        self.shaping = SqrtController(1.0 / np.maximum(g["input_tc"], 0.01), settings.accel_yaw_max, dt)
        self.angle_p = SqrtController(g["ang_p"], self.angle_limit, dt)
        self.alpha_t = low_pass(settings.rat_yaw_fltt_hz, dt)
        self.alpha_e = low_pass(settings.rat_yaw_flte_hz, dt)
        self.alpha_d = low_pass(settings.rat_yaw_fltd_hz, dt)

    def _shape(self, desired: FloatArray, dt: float) -> None:
        s = self.s
        if not s.rate_ff_enabled:  # the target slews to the desired heading, nothing fed forward
            self.shaped = self.shaped + _clip(desired - self.shaped, self.slew * dt)
            return
        want = _clip(self.shaping(desired - self.shaped), self.slew)
        self.shaped_rate = self.shaped_rate + _clip(want - self.shaped_rate, s.accel_yaw_max * dt)
        self.shaped = self.shaped + self.shaped_rate * dt

    def set_target(self, desired: FloatArray) -> None:
        """A SET_ATTITUDE_TARGET heading [rad] (held: the verification re-sends it well within 5 s)."""
        self.desired = np.array(desired, dtype=float)

    def update(self, dt: float) -> None:
        """One loop period: measure, command, then the plant moves for dt with that command."""
        g, veh = self.g, self.vehicle
        self._shape(self.desired, dt)
        demand = _clip(self.shaped_rate + self.angle_p(self.shaped - veh.x), self.s.rate_yaw_max)
        gyro = self.gyro(veh.v)
        self.rate_target = self.rate_target + self.alpha_t * (demand - self.rate_target)
        before = self.error
        self.error = before + self.alpha_e * (self.rate_target - gyro - before)
        self.deriv = self.deriv + self.alpha_d * ((self.error - before) / dt - self.deriv)
        self.integ = _clip(self.integ + g["rat_i"] * self.error * dt, g["imax"])
        out = g["rat_p"] * self.error + self.integ + g["rat_d"] * self.deriv + self.s.rat_yaw_ff * self.rate_target
        self.u = _clip(out, 1.0)
        veh.advance(self.u, dt)


class DepthLoop(_Loop):
    """The depth hold (module docstring), engaged at height 0 on the released (neutral) command."""

    def __init__(self, g: dict[str, FloatArray], plant: PlantModel, actuator: ThrusterMap,
                 settings: FirmwareSettings) -> None:  # fmt: skip
        super().__init__(g, plant, actuator, settings)
        n, dt = self.n, self.dt
        self.err_max = settings.clamp_m(g["pos_p"], down=False)
        self.err_min = -settings.clamp_m(g["pos_p"], down=True)
        self.target = np.zeros(n)  # init_U_controller: the height where the hold engaged
        self.vel_error = np.zeros(n)
        self.acc_error = np.zeros(n)
        self.acc_deriv = np.zeros(n)
        self.imax = np.maximum(g["acc_imax"], settings.throttle_hover)
        self.integ = np.zeros(n)  # init_U_controller: the throttle in (neutral) less the hover throttle
        self.throttle = np.full(n, settings.throttle_hover)
        self.v_last = self.vehicle.v.copy()
        self.limited = np.zeros(n, dtype=bool)
        self.pos_p = SqrtController(g["pos_p"], settings.pilot_accel_z, dt)
        self.alpha_v = low_pass(settings.vel_z_flte_hz, dt)
        self.alpha_a = low_pass(settings.acc_z_flte_hz, dt)
        self.alpha_thr = low_pass(settings.throttle_cutoff_hz, dt)

    def set_target(self, height: FloatArray) -> None:
        """A SET_POSITION_TARGET depth, as height [m, up]: the Z target jumps there (sent once, no shaping)."""
        self.target = np.array(height, dtype=float)

    def update(self, dt: float) -> None:
        """One loop period: measure, command, then the plant moves for dt with that command."""
        g, veh, s = self.g, self.vehicle, self.s
        error = np.minimum(np.maximum(self.target - veh.x, self.err_min), self.err_max)
        self.target = veh.x + error  # AC_P_1D moves the target with the clamp
        vel_demand = self.pos_p(error)
        self.vel_error = self.vel_error + self.alpha_v * (vel_demand - veh.v - self.vel_error)
        acc_demand = g["vel_p"] * self.vel_error
        accel = (veh.v - self.v_last) / dt  # the IMU's vertical acceleration over the last period
        self.v_last = veh.v
        before = self.acc_error
        self.acc_error = before + self.alpha_a * (acc_demand - accel - before)
        self.acc_deriv = (self.acc_error - before) / dt
        grow = ~self.limited | (self.integ * self.acc_error < 0.0)
        self.integ = np.where(grow, _clip(self.integ + g["acc_i"] * self.acc_error * dt, self.imax), self.integ)
        thr_out = (s.throttle_hover + g["acc_p"] * self.acc_error + self.integ + g["acc_d"] * self.acc_deriv
                   + s.acc_z_ff * acc_demand)  # fmt: skip
        self.throttle = np.minimum(np.maximum(self.throttle + self.alpha_thr * (thr_out - self.throttle), 0.0), 1.0)
        self.u = 2.0 * (self.throttle - 0.5)
        self.limited = np.abs(self.u) >= 1.0
        veh.advance(self.u, dt)
