"""The stock ArduSub cascade's step, simulated around an identified plant (issue 12/13: the prediction the report's
``dialect_mapping`` carries, and the error the gain search minimises).

The linear closed loop of :mod:`selfosc_mav.design.ardusub_loop` misses what the firmware does on a real step: the
depth loop saturates its thrusters in a 1 m step and clamps its position error, the heading loop's angle P is a
square-root controller behind an input-shaping time constant, both loops filter, and the thrusters have a dead band
and thrust ∝ u|u| while ArduSub maps thrust to PWM linearly. Here the firmware's equations run at its loop rate
(SCHED_LOOP_RATE 400 in the recorded firmware's parameter dump) on the plant

    α ẍ + k_x ẋ + k_xx |ẋ|ẋ + δ = f(u),    f = the identified :class:`~selfosc_mav.ident.actuator.ThrusterMap`

in the map's force units (:class:`~selfosc_mav.ident.plant.PlantModel`, advanced by its RK4 with the force held
over a loop period, through the map's lag), with the command u saturated at ±1 (AP_Motors6DOF: servo = 1500 ±
400·u). The loops themselves are :mod:`selfosc_mav.design.ardusub_cascade_loops`.

The step is the verification's (:mod:`selfosc_mav.transaction` ``plan_step``, :mod:`selfosc_mav.verify`): the
hold engages on the vehicle as the experiments released it (neutral command, drifting where drag balances the
bias δ, integrators at the neutral command), holds for 2 s, then the target jumps by the step at t = 0 and the
response is sampled at the telemetry rate over max(12/ω0, 15 s); a depth step goes down by 1 m, or by 90 % of
the position-error clamp of the gains under test when 1 m would be cut short. NISE = ∫(y − y_m)² dt /
∫(1 − y_m)² dt on those samples (the trapezoid rule, as verify.py). Many gain sets are simulated at once (one
array element each): the search evaluates a population per pass of the loop.

What is not modelled: sensor noise and telemetry latency, the pilot-input paths, the EKF (the firmware's depth and
heading are taken as the true ones: the traces show no measurable lag), notch filters, SMAX/PDMX limits, and the
heading and depth loops' coupling (each axis alone). Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from selfosc_mav.axes import Axis, spec
from selfosc_mav.design.ardusub_cascade_loops import DepthLoop, YawLoop, inv_sqrt_controller
from selfosc_mav.design.ardusub_gains import DepthGains, Gains, YawGains
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.ident.actuator import LINEAR, ThrusterMap
from selfosc_mav.ident.plant import PlantModel

__all__ = ["FirmwareSettings", "SimulatedSteps", "simulate_steps", "simulated_nise", "simulated_nise_many",
           "verification_plan"]

FloatArray = NDArray[np.float64]

DEG = math.pi / 180.0
#: The verification window: max(12/ω0, 15 s) (transaction.verification_window_s; a test pins them together).
WINDOW_PER_OMEGA0 = 12.0
MIN_WINDOW_S = 15.0
#: A depth step is cut to this share of the position-error clamp when the requested one does not fit, with this
#: tolerance [m] (transaction.CLAMP_SHARE, CLAMP_TOLERANCE_M; pinned by a test).
CLAMP_SHARE = 0.9
CLAMP_TOLERANCE_M = 0.001
#: verify.verify_step_response's ``settle_s``: ALT_HOLD holds this long before the step [s].
SETTLE_S = 2.0


#: Vehicle parameter → (FirmwareSettings field, factor to SI), both eras' names (FirmwareSettings.from_params).
_SCALE: dict[str, tuple[str, float]] = {
    "SCHED_LOOP_RATE": ("loop_hz", 1.0), "ATC_ACCEL_Y_MAX": ("accel_yaw_max", 0.01 * DEG),
    "ATC_RATE_Y_MAX": ("rate_yaw_max", DEG), "ATC_SLEW_YAW": ("slew_yaw", 0.01 * DEG),
    "INS_GYRO_FILTER": ("gyro_filter_hz", 1.0), "ATC_RAT_YAW_FF": ("rat_yaw_ff", 1.0),
    "ATC_RAT_YAW_FLTT": ("rat_yaw_fltt_hz", 1.0), "ATC_RAT_YAW_FLTE": ("rat_yaw_flte_hz", 1.0),
    "ATC_RAT_YAW_FLTD": ("rat_yaw_fltd_hz", 1.0), "PILOT_SPEED_UP": ("pilot_speed_up", 0.01),
    "PILOT_SPEED_DN": ("pilot_speed_dn", 0.01), "PILOT_ACCEL_Z": ("pilot_accel_z", 0.01),
    "PSC_VELZ_FLTE": ("vel_z_flte_hz", 1.0), "PSC_D_VEL_FLTE": ("vel_z_flte_hz", 1.0),
    "PSC_ACCZ_FF": ("acc_z_ff", 0.1), "PSC_D_ACC_FF": ("acc_z_ff", 1.0),
    "PSC_ACCZ_FLTE": ("acc_z_flte_hz", 1.0), "PSC_D_ACC_FLTE": ("acc_z_flte_hz", 1.0),
}  # fmt: skip
#: The names of :data:`_SCALE` (and ATC_RATE_FF_ENAB) that are the same in both eras.
_SHARED_NAMES: tuple[str, ...] = (
    *(n for n in _SCALE if not n.startswith("PSC_")), "ATC_RATE_FF_ENAB",
)


@dataclass(frozen=True)
class FirmwareSettings:
    """The firmware's parameters the mapping does not write, in SI units; the defaults are the recorded firmware's
    (ArduSub 4.7.0-dev 2598e9d4 parameter dump, ../shared/ardusub-sitl-traces/params/)."""

    loop_hz: float = 400.0
    """SCHED_LOOP_RATE [Hz]: both loops and the motors' output run once per period."""
    accel_yaw_max: float = 1100.0 * DEG
    """ATC_ACCEL_Y_MAX 110000 cdeg/s² [rad/s²]: input shaping's acceleration limit (half of it, within 10–120 °/s²,
    is the angle sqrt_controller's)."""
    rate_yaw_max: float = 180.0 * DEG
    """ATC_RATE_Y_MAX 180 °/s [rad/s]: the rate demand's limit."""
    slew_yaw: float = 60.0 * DEG
    """ATC_SLEW_YAW 6000 cdeg/s [rad/s]: the shaped target rate's limit (with ATC_RATE_Y_MAX)."""
    rate_ff_enabled: bool = True
    """ATC_RATE_FF_ENAB 1: the target is shaped and its rate fed forward."""
    gyro_filter_hz: float = 20.0
    """INS_GYRO_FILTER [Hz]: 2-pole low-pass of the gyro the rate PID measures."""
    rat_yaw_ff: float = 0.0
    rat_yaw_fltt_hz: float = 5.0
    rat_yaw_flte_hz: float = 0.0
    rat_yaw_fltd_hz: float = 5.0
    pilot_speed_up: float = 2.0
    """PILOT_SPEED_UP 200 cm/s [m/s]; PILOT_SPEED_DN 0 means the same."""
    pilot_speed_dn: float = 0.0
    pilot_accel_z: float = 2.0
    """PILOT_ACCEL_Z 200 cm/s² [m/s²]: the position sqrt_controller's limit and the clamp's."""
    vel_z_flte_hz: float = 5.0
    acc_z_ff: float = 0.075
    """PSC_ACCZ_FF 0.75 (cm era) → throttle per m/s² (× 0.1)."""
    acc_z_flte_hz: float = 20.0
    throttle_cutoff_hz: float = 2.0
    """AC_PosControl POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ: the motors' throttle low-pass in the depth hold [Hz]."""
    throttle_hover: float = 0.5
    """MOT_THST_HOVER, forced to 0.5 in ArduSub."""
    loop_delay_s: float = 0.0
    """Transport delay inside the hold's loop [s]: measurement latency and the thrusters' command path (the relay
    experiment's fitted transport delay). Zero on the recorded SITL vehicle; a BlueROV2 profile with 20 ms of
    sensor latency put the gains the search chose at ω0 2.4 from a predicted 6 % to a measured 45 % without it."""

    @classmethod
    def parameter_names(cls, era: str) -> tuple[str, ...]:
        """The vehicle parameters :meth:`from_params` reads, in the names of ``era`` ("4.6": PSC_VELZ_/PSC_ACCZ_ in
        cm units; "4.7": PSC_D_VEL_/PSC_D_ACC_ in metres; the yaw, pilot and scheduler names are shared)."""
        depth = ("PSC_VELZ_FLTE", "PSC_ACCZ_FF", "PSC_ACCZ_FLTE") if era == "4.6" else (
            "PSC_D_VEL_FLTE", "PSC_D_ACC_FF", "PSC_D_ACC_FLTE")  # fmt: skip
        return (*_SHARED_NAMES, *depth)

    @classmethod
    def from_params(cls, params: Mapping[str, float], loop_delay_s: float = 0.0) -> FirmwareSettings:
        """From a vehicle's parameters by name (either era; missing ones keep the defaults), with the loop's delay."""
        values: dict[str, float | bool] = {"loop_delay_s": max(float(loop_delay_s), 0.0)}
        for name, (field, factor) in _SCALE.items():
            if name in params and math.isfinite(params[name]):
                values[field] = float(params[name]) * factor
        if "ATC_RATE_FF_ENAB" in params:
            values["rate_ff_enabled"] = params["ATC_RATE_FF_ENAB"] != 0.0
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in known})  # type: ignore[arg-type]

    def differing(self, other: FirmwareSettings | None = None) -> dict[str, tuple[float | bool, float | bool]]:
        """The fields (but the loop delay) that differ from ``other`` (default: the recorded firmware's defaults) by
        more than float32 rounding (a parameter's value and its unit conversion): name → (this, other)."""
        other = other or FirmwareSettings()
        return {f.name: (getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
                if f.name != "loop_delay_s"
                and not math.isclose(getattr(self, f.name), getattr(other, f.name), rel_tol=1e-6)}  # fmt: skip

    @property
    def speed_down(self) -> float:
        """The downward speed limit [m/s] (ArduSub get_pilot_speed_dn: 0 means PILOT_SPEED_UP)."""
        return self.pilot_speed_dn or self.pilot_speed_up

    def clamp_m(self, pos_p: FloatArray | float, down: bool = True) -> FloatArray:
        """AC_PosControl's Z position-error clamp [m] for PSC_POSZ_P ``pos_p`` (1.11 m at the defaults)."""
        speed = self.speed_down if down else self.pilot_speed_up
        return inv_sqrt_controller(np.full(np.shape(pos_p), speed), np.asarray(pos_p, dtype=float),
                                   self.pilot_accel_z)  # fmt: skip


def verification_plan(
    axis: Axis | str, mf: ModelFunction, gains: Sequence[Gains], settings: FirmwareSettings,
    step: float | None = None, duration_s: float | None = None,
) -> tuple[FloatArray, float]:  # fmt: skip
    """The verification's step per gain set [rad or m] and its window [s], as transaction.plan_step chooses them:
    the axis's default step (30°, 1 m down) cut to :data:`CLAMP_SHARE` of each depth set's clamp when it exceeds
    it by more than :data:`CLAMP_TOLERANCE_M`; the window max(12/ω0, 15 s)."""
    s = spec(axis)
    requested = s.default_verify_step_si if step is None else float(step)
    window = max(WINDOW_PER_OMEGA0 / mf.omega0_rad_s, MIN_WINDOW_S) if duration_s is None else float(duration_s)
    steps = np.full(len(gains), requested)
    if not s.wrapped:
        fits = CLAMP_SHARE * settings.clamp_m(np.array([g.pos_p for g in gains if isinstance(g, DepthGains)]))
        steps = np.where(steps > fits + CLAMP_TOLERANCE_M, fits, steps)
    return steps, window


@dataclass(frozen=True)
class SimulatedSteps:
    """Steps of several gain sets: rows of ``y`` (normalized: 1 = the target) and ``u`` (command, ±1) at ``t``."""

    t: FloatArray
    """Sample times from the target's jump [s] (the telemetry rate)."""
    y: FloatArray
    u: FloatArray
    step: FloatArray
    """Each set's step [rad or m]."""


def _arrays(gains: Sequence[Gains]) -> dict[str, FloatArray]:
    kind = type(gains[0])
    if any(type(g) is not kind for g in gains):
        raise ValueError("simulate_steps takes gain sets of one axis at a time")
    names = [f.name for f in fields(kind)]
    return {n: np.array([float(getattr(g, n)) for g in gains]) for n in names}


def simulate_steps(
    axis: Axis | str, gains: Sequence[Gains], plant: PlantModel, actuator: ThrusterMap | None = None, *,
    step: FloatArray | float, duration_s: float, settings: FirmwareSettings | None = None,
    sample_hz: float = 100.0, settle_s: float = SETTLE_S,
) -> SimulatedSteps:  # fmt: skip
    """Each gain set's verification step on ``plant`` through ``actuator`` (module docstring).

    Parameters
    ----------
    axis : Axis
        ``yaw`` (heading step to starboard) or ``heave`` (depth step down; x is up).
    gains : sequence of YawGains or DepthGains
        The cascades to simulate (one axis); one row of the result each.
    plant : PlantModel
        α ẍ + k_x ẋ + k_xx|ẋ|ẋ + δ = f, in the map's force units (command units for a linear map).
    actuator : ThrusterMap, optional
        u → f (None: linear).
    step : float or array
        Step size per set [rad or m]: > 0 to starboard / down (the verification's), < 0 the other way.
    duration_s : float
        Recorded window [s].
    settings : FirmwareSettings, optional
        The firmware's other parameters (default: the recorded firmware's).
    sample_hz : float
        Telemetry rate the response is sampled at [Hz].
    settle_s : float
        Time the hold holds before the step [s]: engaged on the released vehicle (drifting at the speed where drag
        balances δ, integrators at the neutral command), as verify.py enters ALT_HOLD and settles.
    """
    if not gains:
        raise ValueError("simulate_steps needs at least one gain set")
    settings = settings or FirmwareSettings()
    actuator = actuator or LINEAR
    a = spec(axis).axis
    want = YawGains if a is Axis.YAW else DepthGains
    if not isinstance(gains[0], want):
        raise ValueError(f"axis {a} takes {want.__name__}, got {type(gains[0]).__name__}")
    g = _arrays(gains)
    steps = np.broadcast_to(np.asarray(step, dtype=float), (len(gains),)).copy()
    if np.any(~np.isfinite(steps)) or np.any(steps == 0.0):
        raise ValueError(f"steps must be finite and non-zero, got {steps!r}")
    dt = 1.0 / settings.loop_hz
    per_sample = max(1, round(settings.loop_hz / sample_hz))
    n_samples = math.ceil(duration_s * settings.loop_hz / per_sample) + 1
    loop = YawLoop(g, plant, actuator, settings) if a is Axis.YAW else DepthLoop(g, plant, actuator, settings)
    ys = np.empty((len(gains), n_samples))
    us = np.empty_like(ys)
    # a diverging set overflows to inf/NaN quietly (its NISE is ∞); the others are unaffected
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(round(settle_s * settings.loop_hz)):
            loop.update(dt)
        x0 = loop.x.copy()
        target = steps if a is Axis.YAW else -steps  # depth goes down: the height target drops
        loop.set_target(x0 + target)
        for k in range(n_samples):
            ys[:, k] = (loop.x - x0) / target
            us[:, k] = loop.u
            for _ in range(per_sample):
                loop.update(dt)
    t = np.arange(n_samples, dtype=np.float64) * (per_sample * dt)
    return SimulatedSteps(t=t, y=ys, u=us, step=steps)


def simulated_nise(
    axis: Axis | str, gains: Sequence[Gains], plant: PlantModel, actuator: ThrusterMap | None, mf: ModelFunction, *,
    settings: FirmwareSettings | None = None, step: float | None = None, duration_s: float | None = None,
    sample_hz: float = 100.0,
) -> tuple[FloatArray, SimulatedSteps]:  # fmt: skip
    """NISE of each set's simulated verification step against the model function (∞ for a diverging one)."""
    settings = settings or FirmwareSettings()
    steps, window = verification_plan(axis, mf, gains, settings, step, duration_s)
    sim = simulate_steps(axis, gains, plant, actuator, step=steps, duration_s=window, settings=settings,
                         sample_hz=sample_hz)  # fmt: skip
    return _nise(sim.t, sim.y, mf, window), sim


def simulated_nise_many(
    axis: Axis | str, requests: Sequence[tuple[Sequence[Gains], ModelFunction]], plant: PlantModel,
    actuator: ThrusterMap | None, *, settings: FirmwareSettings | None = None, sample_hz: float = 100.0,
) -> list[FloatArray]:  # fmt: skip
    """:func:`simulated_nise` of several (gain sets, model function) pairs on one plant, map and firmware, from one
    simulation of all their sets over the longest window (each request's NISE over its own).

    The same numbers as one call each: a set's simulation is elementwise its own (no array operation mixes sets)
    and causal, so the longer window only adds samples after the ones a request keeps. The cost of the
    simulation is the number of loop periods, not of sets (a few µs of numpy dispatch each, arrays of hundreds
    of elements cost hardly more than one): the ω0 candidates' screening (tune.design_and_plan) runs their
    searches' passes together.
    """
    settings = settings or FirmwareSettings()
    plans = [verification_plan(axis, mf, gains, settings) for gains, mf in requests]
    every = [g for gains, _ in requests for g in gains]
    steps = np.concatenate([s for s, _ in plans])
    sim = simulate_steps(axis, every, plant, actuator, step=steps, duration_s=max(w for _, w in plans),
                         settings=settings, sample_hz=sample_hz)  # fmt: skip
    out = []
    row = 0
    for (gains, mf), (_, window) in zip(requests, plans, strict=True):
        out.append(_nise(sim.t, sim.y[row:row + len(gains)], mf, window))
        row += len(gains)
    return out


def _nise(t_all: FloatArray, y_all: FloatArray, mf: ModelFunction, window: float) -> FloatArray:
    """NISE of each row of ``y_all`` (normalized steps at ``t_all``) against ``mf`` over ``window`` (∞: diverged)."""
    keep = t_all <= window + 1e-9
    t, y = t_all[keep], y_all[:, keep]
    ym = np.asarray(mf.step_response(t), dtype=float)
    err = np.trapezoid((y - ym) ** 2, t, axis=1) / float(np.trapezoid((1.0 - ym) ** 2, t))
    return np.where(np.all(np.isfinite(y), axis=1), err, math.inf)
