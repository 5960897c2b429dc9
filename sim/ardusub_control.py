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

from collections.abc import Mapping

from sim.ardusub_depth import DEPTH_46_TO_47, ArduSubDepthHold
from sim.ardusub_yaw import ArduSubYawHold

__all__ = ["DEPTH_46_TO_47", "ArduSubDepthHold", "ArduSubYawHold", "ardusub_hold"]


def ardusub_hold(axis: str, wrap: bool, params: Mapping[str, float]) -> ArduSubYawHold | ArduSubDepthHold:
    """Hold factory for ``--autopilot ardusub``: heading for axis ``YAW``, depth otherwise."""
    if axis == "YAW":
        return ArduSubYawHold(axis, wrap, params)
    return ArduSubDepthHold(axis, wrap, params)
