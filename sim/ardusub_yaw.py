"""ArduSub-like heading hold for ``--autopilot ardusub`` (the module docstring of :mod:`sim.ardusub_control`
describes the cascade and its simplifications).

Where this module goes beyond that description (firmware read at ArduPilot master; checked against the recorded
SITL steps, tests/sim/test_replay_yaw.py):

* the rate PID measures the gyro after the INS_GYRO_FILTER 2-pole low-pass (AP_InertialSensor_Backend applies
  ``_gyro_filter``; AC_AttitudeControl_Sub::rate_controller_run uses ``get_gyro_latest``, the filtered gyro);
* the yaw integrator is never frozen for saturation: AP_Motors6DOF's stabilizing mixers clear ``limit.yaw`` and
  never set it, so only ATC_RAT_YAW_IMAX bounds it;
* :meth:`ArduSubYawHold.set_attitude_target` is ALT_HOLD's SET_ATTITUDE_TARGET: 5 s after the last message
  the hold returns to the heading it engaged on (``last_pilot_heading``); :meth:`ArduSubYawHold.set_target`
  holds without a timeout.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from sim.ardusub_common import DEG, LowPass2p, Pid, param, sqrt_controller
from sim.physics import wrap_pi

ATTITUDE_TARGET_TIMEOUT_S = 5.0
"""ArduSub mode_althold.cpp ModeAlthold::run_pre: a SET_ATTITUDE_TARGET counts while
``tnow - set_attitude_target_no_gps.last_message_ms < 5000``; after that the pilot path holds last_pilot_heading."""


class ArduSubYawHold:
    """Heading hold: input shaping, angle sqrt_controller, rate PID (see module docstring)."""

    def __init__(self, axis: str, wrap: bool, params: Mapping[str, float]) -> None:
        self.axis = axis
        self.wrap = wrap
        self.engaged = False
        self.target = 0.0  # desired heading (what the GCS set) [rad]
        self.shaped = 0.0  # attitude target [rad]
        self.shaped_rate = 0.0  # target rate fed forward [rad/s]
        self.pilot_heading = 0.0  # sub.last_pilot_heading: the heading when the hold engaged [rad]
        self.attitude_target_age_s = math.inf  # since the last set_attitude_target [s]
        self.pid = Pid()
        self.gyro_filter = LowPass2p(0.0)
        self.configure(params)

    def configure(self, params: Mapping[str, float]) -> None:
        self.ang_p = param(params, "ATC_ANG_YAW_P", 6.0)
        self.input_tc = param(params, "ATC_INPUT_TC", 0.15)
        self.accel_max = param(params, "ATC_ACCEL_Y_MAX", 110000.0) / 100.0 * DEG  # cdeg/s² → rad/s²
        rate_max = param(params, "ATC_RATE_Y_MAX", 180.0) * DEG
        self.rate_max = rate_max if rate_max > 0.0 else math.inf
        slew = param(params, "ATC_SLEW_YAW", 6000.0) / 100.0 * DEG
        self.slew = min(self.rate_max, slew) if slew > 0.0 else self.rate_max
        self.ff_enabled = param(params, "ATC_RATE_FF_ENAB", 1.0) != 0.0
        # the rate loop sees the gyro after AP_InertialSensor's INS_GYRO_FILTER low-pass (get_gyro_latest)
        self.gyro_filter.cutoff_hz = param(params, "INS_GYRO_FILTER", 20.0)
        self.pid.set_gains(param(params, "ATC_RAT_YAW_P", 0.18), param(params, "ATC_RAT_YAW_I", 0.018),
                           param(params, "ATC_RAT_YAW_D", 0.0), param(params, "ATC_RAT_YAW_FF", 0.0),
                           param(params, "ATC_RAT_YAW_IMAX", 0.222), param(params, "ATC_RAT_YAW_FLTT", 5.0),
                           param(params, "ATC_RAT_YAW_FLTE", 0.0), param(params, "ATC_RAT_YAW_FLTD", 5.0))  # fmt: skip

    def engage(self, x: float, rate: float, u_prev: float) -> None:
        self.engaged = True
        self.target = self.shaped = self.pilot_heading = wrap_pi(x)
        self.shaped_rate = 0.0
        self.attitude_target_age_s = math.inf
        self.pid.reset(u_prev)
        self.gyro_filter.reset(rate)

    def disengage(self) -> None:
        self.engaged = False

    def set_target(self, x_ref: float) -> None:
        """Hold ``x_ref`` [rad] until told otherwise (no timeout)."""
        self.target = wrap_pi(x_ref)
        self.attitude_target_age_s = math.inf

    def set_attitude_target(self, x_ref: float) -> None:
        """A SET_ATTITUDE_TARGET heading [rad], as ALT_HOLD takes it: held while messages keep coming, and
        :data:`ATTITUDE_TARGET_TIMEOUT_S` after the last one the hold returns to :attr:`pilot_heading`
        (mode_althold.cpp: ``last_pilot_heading`` is not updated while the target is in use)."""
        self.target = wrap_pi(x_ref)
        self.attitude_target_age_s = 0.0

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
        if self.attitude_target_age_s < ATTITUDE_TARGET_TIMEOUT_S:
            self.attitude_target_age_s += dt_s
            if self.attitude_target_age_s >= ATTITUDE_TARGET_TIMEOUT_S:
                self.target = self.pilot_heading
        self._shape(dt_s)
        a_max = min(max(self.accel_max / 2.0, 10.0 * DEG), 120.0 * DEG)
        e = wrap_pi(self.shaped - x)
        demand = self.shaped_rate + sqrt_controller(e, self.ang_p, a_max, dt_s)
        demand = max(-self.rate_max, min(self.rate_max, demand))
        # AP_Motors6DOF never sets limit.yaw (output_armed_stabilizing_vectored[_6dof] clears it and only the
        # throttle limits are set), so the rate integrator is bounded by IMAX alone, saturated or not
        u = self.pid.update(demand, self.gyro_filter.apply(rate, dt_s), dt_s, False)
        if u != u:
            return 0.0
        return 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)
