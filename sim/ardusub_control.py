"""ArduSub-like hold cascades for ``--autopilot ardusub`` (shared/reference/ardusub-mavlink.md §6, §7).

Heading (STABILIZE, ALT_HOLD), after AC_AttitudeControl::input_euler_angle_roll_pitch_yaw and
attitude_controller_run_quat:

1. target shaping (ATC_RATE_FF_ENAB = 1): the shaped target rate is ``sqrt_controller(desired − target,
   1/ATC_INPUT_TC, ATC_ACCEL_Y_MAX)``, limited to the slew rate min(ATC_RATE_Y_MAX, ATC_SLEW_YAW/100) and
   changed by at most ATC_ACCEL_Y_MAX·dt per step; the target integrates it. With ATC_RATE_FF_ENAB = 0 the
   target moves to the desired heading at the slew rate and no rate is fed forward.
2. angle loop: rate demand = shaped rate + ``sqrt_controller(target − ψ, ATC_ANG_YAW_P, a_max)`` with
   a_max = clamp(ATC_ACCEL_Y_MAX/2, 10, 120) °/s², limited to ATC_RATE_Y_MAX.
3. rate PID (AC_PID) on the gyro seen through INS_GYRO_FILTER's 2-pole low-pass: u = P·e + I + D·ė + FF·target,
   integrator clamped to ±ATC_RAT_YAW_IMAX only (AP_Motors6DOF's vectored mixers never set limit.yaw, so it is
   not frozen on saturation); target/error/derivative low-passes at FLTT/FLTE/FLTD. A SET_ATTITUDE_TARGET heading
   is held 5 s after the last one, then the heading held before it returns (mode_althold.cpp).

Depth (ALT_HOLD), after AC_PosControl's z cascade, metre units inside (the ≤ 4.6 cm-era parameters are
converted: ACCZ_P/I/D × 0.1, ACCZ_IMAX × 0.001, VELZ_IMAX × 0.01):

1. position error clamped to ±inv_sqrt_controller(PILOT_SPEED_UP/DN, PSC_POSZ_P, PILOT_ACCEL_Z) — the target is
   moved with it, so a step beyond ≈ 1 + 2/(2·P²) m is cut short — then velocity demand =
   ``sqrt_controller(error, PSC_POSZ_P, PILOT_ACCEL_Z)``;
2. acceleration demand = PID_Basic(VELZ_P, VELZ_I, VELZ_D, IMAX; error low-pass FLTE);
3. throttle = PSC_ACCZ_FF·demand + PID(ACCZ_P/I/D, IMAX ≥ hover) on (demand − measured acceleration), error
   low-passed at FLTE, through the motors' 2 Hz throttle filter, clamped 0..1; u = 2·(throttle − 0.5).
   Details and sources: :mod:`sim.ardusub_depth`.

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

from collections.abc import Mapping

from sim.ardusub_depth import DEPTH_46_TO_47, ArduSubDepthHold
from sim.ardusub_yaw import ArduSubYawHold

__all__ = ["DEPTH_46_TO_47", "ArduSubDepthHold", "ArduSubYawHold", "ardusub_hold"]


def ardusub_hold(axis: str, wrap: bool, params: Mapping[str, float]) -> ArduSubYawHold | ArduSubDepthHold:
    """Hold factory for ``--autopilot ardusub``: heading for axis ``YAW``, depth otherwise."""
    if axis == "YAW":
        return ArduSubYawHold(axis, wrap, params)
    return ArduSubDepthHold(axis, wrap, params)
