"""Plant models of the paper (Miskovic, Vukic, Omerdic), yaw and heave simulated at once.

Every axis obeys α·ẍ + d(ẋ) + δ = τ with one of the paper's drag laws

* eq. (1) linear drag      d(ẋ) = k_x·ẋ                      (:class:`LinearDragAxis`)
* eq. (2) quadratic drag   d(ẋ) = k_xx·|ẋ|·ẋ                 (:class:`QuadraticDragAxis`)
* eq. (15) both ("affine") d(ẋ) = k_x·ẋ + k_xx·|ẋ|·ẋ         (:class:`AffineDragAxis`)

and τ = full_scale · f, where f is the thruster output (fraction of full scale) that follows the
commanded u ∈ [−1, 1] through :class:`Thruster` (saturation, dead band, thrust curve, reverse ratio) and
an optional first-order lag. Integration is classic fixed-step RK4 on (x, ẋ, f) with plain floats (no numpy
per step: this loop runs thousands of times per wall second at ``--speedup 20``).

Units: yaw x = heading ψ [rad] (clockwise positive), α [kg·m²], k_x [N·m·s/rad], k_xx [N·m·s²/rad²],
δ and τ [N·m]. Heave x = −depth [m] (up positive), α [kg], k_x [N·s/m], k_xx [N·s²/m²], δ = weight − buoyancy
and τ [N].
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

from sim.profile import DragModel, HeaveProfile, ThrusterProfile, VehicleProfile, YawProfile

TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (−π, π] [rad]."""
    a = math.fmod(angle_rad + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


class Thruster:
    """Static thruster map u → f (fraction of full scale) plus the lag time constant.

    Parameters
    ----------
    dead_band_us : float
        |u|·400 µs at or below this gives zero thrust (ESC dead band around 1500 µs).
    curve : {"linear", "quadratic"}
        f = u or f = u·|u| (after the dead band, like ArduPilot's SITL submarine).
    reverse_ratio : float
        Thrust scale for u < 0 (T200 thrusters are weaker in reverse).
    time_constant_s : float
        First-order lag of f towards the static map [s]; 0 = none.
    """

    def __init__(self, cfg: ThrusterProfile) -> None:
        self.dead_band = cfg.dead_band_us / 400.0
        self.quadratic = cfg.curve == "quadratic"
        self.reverse_ratio = cfg.reverse_ratio
        self.time_constant_s = cfg.time_constant_s

    def static(self, u: float) -> float:
        """Thrust fraction for command u (saturated to ±1) in steady state."""
        if u != u:  # NaN: no thrust
            return 0.0
        u = 1.0 if u > 1.0 else (-1.0 if u < -1.0 else u)
        if -self.dead_band <= u <= self.dead_band and self.dead_band > 0.0:
            return 0.0
        f = u * abs(u) if self.quadratic else u
        return f * self.reverse_ratio if f < 0.0 else f


class AxisModel:
    """α·ẍ + drag(ẋ) + δ = full_scale·f; subclasses define :meth:`drag`.

    Attributes carry SI units: ``alpha`` (kg or kg·m²), ``bias`` (N or N·m), ``full_scale`` (N or N·m).
    """

    kind: DragModel = "affine"

    def __init__(
        self, alpha: float, k_lin: float, k_quad: float, bias: float, full_scale: float, thruster: Thruster
    ) -> None:
        self.alpha = alpha
        self.k_lin = k_lin
        self.k_quad = k_quad
        self.bias = bias
        self.full_scale = full_scale
        self.thruster = thruster

    def drag(self, v: float) -> float:
        """Drag force/moment at velocity v (same sign as v)."""
        return self.k_lin * v + self.k_quad * abs(v) * v

    def step(self, x: float, v: float, f: float, u: float, delta: float, dt: float) -> tuple[float, float, float]:
        """One RK4 step of length dt [s] with command u held constant; δ given for this step.

        Returns the new (x, ẋ, f). With no thruster lag f jumps to the static map at the start of the step.
        """
        fc = self.thruster.static(u)
        tc = self.thruster.time_constant_s
        a = self.alpha
        fs = self.full_scale
        kl = self.k_lin  # drag inlined (k_lin·v + k_quad·|v|·v): the hot loop avoids method calls;
        kq = self.k_quad  # the profile validator keeps k_quad = 0 for eq. (1) and k_lin = 0 for eq. (2)
        if tc <= 0.0:
            force = fs * fc - delta
            k1v = (force - kl * v - kq * abs(v) * v) / a
            v2 = v + 0.5 * dt * k1v
            k2v = (force - kl * v2 - kq * abs(v2) * v2) / a
            v3 = v + 0.5 * dt * k2v
            k3v = (force - kl * v3 - kq * abs(v3) * v3) / a
            v4 = v + dt * k3v
            k4v = (force - kl * v4 - kq * abs(v4) * v4) / a
            x_new = x + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v_new = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            return x_new, v_new, fc
        inv_tc = 1.0 / tc
        k1v = (fs * f - delta - kl * v - kq * abs(v) * v) / a
        k1f = (fc - f) * inv_tc
        v2 = v + 0.5 * dt * k1v
        f2 = f + 0.5 * dt * k1f
        k2v = (fs * f2 - delta - kl * v2 - kq * abs(v2) * v2) / a
        k2f = (fc - f2) * inv_tc
        v3 = v + 0.5 * dt * k2v
        f3 = f + 0.5 * dt * k2f
        k3v = (fs * f3 - delta - kl * v3 - kq * abs(v3) * v3) / a
        k3f = (fc - f3) * inv_tc
        v4 = v + dt * k3v
        f4 = f + dt * k3f
        k4v = (fs * f4 - delta - kl * v4 - kq * abs(v4) * v4) / a
        k4f = (fc - f4) * inv_tc
        x_new = x + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v_new = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        f_new = f + dt / 6.0 * (k1f + 2.0 * k2f + 2.0 * k3f + k4f)
        return x_new, v_new, f_new


class LinearDragAxis(AxisModel):
    """Paper eq. (1): α·ẍ + k_x·ẋ + δ = τ."""

    kind: DragModel = "linear"

    def drag(self, v: float) -> float:
        return self.k_lin * v


class QuadraticDragAxis(AxisModel):
    """Paper eq. (2): α·ẍ + k_xx·|ẋ|·ẋ + δ = τ."""

    kind: DragModel = "quadratic"

    def drag(self, v: float) -> float:
        return self.k_quad * abs(v) * v


class AffineDragAxis(AxisModel):
    """Paper eq. (15) (with |ẋ|, as the drag term is meant): α·ẍ + k_x·ẋ + k_xx·|ẋ|·ẋ + δ = τ."""

    kind: DragModel = "affine"


_AXIS_CLASSES: dict[DragModel, type[AxisModel]] = {
    "linear": LinearDragAxis,
    "quadratic": QuadraticDragAxis,
    "affine": AffineDragAxis,
}


def yaw_axis(p: YawProfile) -> AxisModel:
    """The yaw axis model of a profile."""
    cls = _AXIS_CLASSES[p.model]
    return cls(
        p.alpha, p.k_r_N_m_s_per_rad, p.k_rr_N_m_s2_per_rad2, p.bias_N_m, p.full_scale_N_m, Thruster(p.thrusters)
    )


def heave_axis(p: HeaveProfile) -> AxisModel:
    """The heave axis model of a profile (x up positive, δ = weight − buoyancy)."""
    cls = _AXIS_CLASSES[p.model]
    return cls(p.alpha, p.k_w_N_s_per_m, p.k_ww_N_s2_per_m2, p.bias_N, p.full_scale_N, Thruster(p.thrusters))


@dataclass
class Measurement:
    """What the vehicle's sensors report (possibly delayed and noisy)."""

    heading_rad: float
    """Wrapped to (−π, π]."""
    yaw_rate_rad_s: float
    depth_m: float
    """Positive below the surface."""
    climb_m_s: float
    """Vertical speed, up positive."""


class Plant:
    """Yaw and heave of one vehicle, integrated together with a fixed step.

    The heave state is x = −depth; the vehicle cannot rise above the surface (depth 0: upward speed is
    cut to zero there) nor sink below the sea floor (``floor_depth_m``: downward speed cut to zero).
    """

    def __init__(self, profile: VehicleProfile, dt_s: float, seed: int = 0) -> None:
        if not 0.0 < dt_s <= 1.0 / 200.0 + 1e-12:
            raise ValueError("physics step must be at most 1/200 s")
        self.profile = profile
        self.dt_s = dt_s
        self.yaw = yaw_axis(profile.yaw)
        self.heave = heave_axis(profile.heave)
        self.floor_x = -profile.heave.floor_depth_m
        self.psi = math.radians(profile.yaw.initial_heading_deg)
        self.r = 0.0
        self.f_yaw = 0.0
        self.z = -profile.heave.initial_depth_m
        self.w = 0.0
        self.f_heave = 0.0
        self.time_s = 0.0
        self.rng = random.Random(seed)
        cur = profile.current
        self.current_amp = cur.yaw_amplitude_N_m
        self.current_omega = TWO_PI / cur.period_s
        self.current_phase = self.rng.uniform(0.0, TWO_PI) if cur.yaw_amplitude_N_m > 0.0 else 0.0
        # drawn after the yaw phase and only with a heave current: runs without one keep their random sequence
        self.current_heave_amp = cur.heave_amplitude_N
        self.current_heave_phase = self.rng.uniform(0.0, TWO_PI) if cur.heave_amplitude_N > 0.0 else 0.0
        sens = profile.sensors
        self.heading_noise = math.radians(sens.heading_noise_deg)
        self.depth_noise = sens.depth_noise_m
        delay_steps = round(sens.latency_s / dt_s)
        self._history: deque[tuple[float, float, float, float]] = deque(maxlen=delay_steps + 1)
        self._history.append((self.psi, self.r, self.z, self.w))
        self._noise_psi = 0.0
        self._noise_depth = 0.0
        self._draw_noise()

    def _draw_noise(self) -> None:
        # one draw per step (not per reading), so the noise sequence depends on vehicle time only
        if self.heading_noise > 0.0:
            self._noise_psi = self.rng.gauss(0.0, self.heading_noise)
        if self.depth_noise > 0.0:
            self._noise_depth = self.rng.gauss(0.0, self.depth_noise)

    def yaw_bias(self, t: float) -> float:
        """δ_ψ(t) [N·m]: constant bias plus the slowly varying current, if any."""
        if self.current_amp == 0.0:
            return self.yaw.bias
        return self.yaw.bias + self.current_amp * math.sin(self.current_omega * t + self.current_phase)

    def heave_bias(self, t: float) -> float:
        """δ_z(t) [N]: weight − buoyancy plus the slowly varying current's heave force, if any."""
        if self.current_heave_amp == 0.0:
            return self.heave.bias
        return self.heave.bias + self.current_heave_amp * math.sin(self.current_omega * t + self.current_heave_phase)

    def step(self, u_yaw: float, u_heave: float) -> None:
        """Advance one step with normalized commands held (u > 0: yaw right / up)."""
        dt = self.dt_s
        delta_yaw = self.yaw_bias(self.time_s + 0.5 * dt)
        self.psi, self.r, self.f_yaw = self.yaw.step(self.psi, self.r, self.f_yaw, u_yaw, delta_yaw, dt)
        delta_heave = self.heave_bias(self.time_s + 0.5 * dt)
        z, w, self.f_heave = self.heave.step(self.z, self.w, self.f_heave, u_heave, delta_heave, dt)
        if z > 0.0:
            z = 0.0
            w = min(w, 0.0)
        elif z < self.floor_x:
            z = self.floor_x
            w = max(w, 0.0)
        self.z, self.w = z, w
        self.time_s += dt
        self._history.append((self.psi, self.r, z, w))
        if self.heading_noise > 0.0 or self.depth_noise > 0.0:
            self._draw_noise()

    @property
    def heading_unwrapped_rad(self) -> float:
        """True heading, not wrapped [rad]."""
        return self.psi

    @property
    def depth_m(self) -> float:
        """True depth [m], positive below the surface."""
        return -self.z

    def measure(self) -> Measurement:
        """Sensor readings: the state ``latency_s`` ago, plus this step's Gaussian noise if configured."""
        psi, r, z, w = self._history[0]
        return Measurement(wrap_pi(psi + self._noise_psi), r, -z + self._noise_depth, w)
