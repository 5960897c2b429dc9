"""Vehicle truth profiles: TOML files validated by pydantic (unknown keys are errors naming key and file).

A profile is the simulator's *truth* about a vehicle: plant coefficients per axis (SI units in every key
name), the thrusters and the optional realism (noise, latency, current). It is read only by ``sim``.
Profiles shipped with the project live in ``params/sim/<name>.toml``; a user may pass any path.
"""

from __future__ import annotations

import math
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

DragModel = Literal["linear", "quadratic", "affine"]
"""Paper models: (1) linear drag, (2) quadratic drag, (15) both ("affine")."""

PROFILE_DIR_ENV = "SELFOSC_SIM_PROFILES"


class ProfileError(ValueError):
    """A profile file is missing, is not TOML, or does not validate (message names file and key)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ThrusterProfile(_Strict):
    """How a normalized axis command u ∈ [−1, 1] becomes thrust (fraction of full scale).

    ``dead_band_us``: |PWM − 1500| at or below this gives no thrust (ESC dead band, µs; 400 µs = full).
    ``curve``: "linear" (f = u) or "quadratic" (f = u·|u|, like T200 / ArduPilot SITL).
    ``reverse_ratio``: thrust in reverse relative to forward (T200 ≈ 0.8); 1 = symmetric.
    ``time_constant_s``: first-order lag of the thrust (0 = instantaneous).
    """

    dead_band_us: float = Field(0.0, ge=0.0, le=200.0)
    curve: Literal["linear", "quadratic"] = "linear"
    reverse_ratio: float = Field(1.0, gt=0.0, le=2.0)
    time_constant_s: float = Field(0.0, ge=0.0, le=5.0)


class YawProfile(_Strict):
    """Yaw: I·ψ̈ + k_r·ψ̇ + k_rr·|ψ̇|·ψ̇ + δ_ψ = τ_N, τ_N = full_scale_N_m · thrust(u).

    ψ is heading [rad], positive clockwise (yaw right); δ_ψ > 0 is a constant moment to port.
    """

    model: DragModel
    inertia_kg_m2: float = Field(gt=0.0)
    added_inertia_kg_m2: float = Field(0.0, ge=0.0)
    k_r_N_m_s_per_rad: float = Field(0.0, ge=0.0)
    k_rr_N_m_s2_per_rad2: float = Field(0.0, ge=0.0)
    bias_N_m: float = 0.0
    full_scale_N_m: float = Field(gt=0.0)
    initial_heading_deg: float = 0.0
    thrusters: ThrusterProfile = ThrusterProfile()

    @model_validator(mode="after")
    def _drag_matches_model(self) -> YawProfile:
        _check_drag(self.model, self.k_r_N_m_s_per_rad, self.k_rr_N_m_s2_per_rad2, "yaw")
        return self

    @property
    def alpha(self) -> float:
        """Effective inertia [kg·m²] (rigid body + added)."""
        return self.inertia_kg_m2 + self.added_inertia_kg_m2


class HeaveProfile(_Strict):
    """Heave in x = −depth (up positive): m·ẍ + k_w·ẋ + k_ww·|ẋ|·ẋ + δ_z = τ_Z.

    δ_z = weight − buoyancy [N] (> 0 sinks). τ_Z = full_scale_N · thrust(u), u > 0 up.
    """

    model: DragModel
    mass_kg: float = Field(gt=0.0)
    added_mass_kg: float = Field(0.0, ge=0.0)
    k_w_N_s_per_m: float = Field(0.0, ge=0.0)
    k_ww_N_s2_per_m2: float = Field(0.0, ge=0.0)
    bias_N: float = 0.0
    full_scale_N: float = Field(gt=0.0)
    initial_depth_m: float = Field(5.0, ge=0.0)
    floor_depth_m: float = Field(100.0, gt=0.0)
    thrusters: ThrusterProfile = ThrusterProfile()

    @model_validator(mode="after")
    def _checks(self) -> HeaveProfile:
        _check_drag(self.model, self.k_w_N_s_per_m, self.k_ww_N_s2_per_m2, "heave")
        if self.initial_depth_m > self.floor_depth_m:
            raise ValueError("initial_depth_m is below floor_depth_m")
        return self

    @property
    def alpha(self) -> float:
        """Effective mass [kg] (rigid body + added)."""
        return self.mass_kg + self.added_mass_kg


class SensorProfile(_Strict):
    """Optional measurement realism, all off in the paper profiles.

    Noise is Gaussian, seeded by ``--seed``. ``latency_s`` delays the *measured values* reported in
    telemetry (the message timestamps stay the emission time, like a lagging estimator).
    """

    heading_noise_deg: float = Field(0.0, ge=0.0)
    depth_noise_m: float = Field(0.0, ge=0.0)
    latency_s: float = Field(0.0, ge=0.0, le=2.0)


class CurrentProfile(_Strict):
    """Slowly varying current as an extra yaw moment and heave force, off by default (amplitudes 0).

    δ_ψ(t) = bias_N_m + yaw_amplitude_N_m·sin(2πt/period_s + φ_ψ) and
    δ_z(t) = bias_N + heave_amplitude_N·sin(2πt/period_s + φ_z); the phases φ are drawn from ``--seed``
    (each only when its amplitude is > 0, so a profile without a current keeps its noise sequence).
    """

    yaw_amplitude_N_m: float = Field(0.0, ge=0.0)
    heave_amplitude_N: float = Field(0.0, ge=0.0)
    period_s: float = Field(120.0, gt=0.0)


class VehicleProfile(_Strict):
    """One simulated vehicle: both axes at once plus realism options and parameter defaults."""

    name: str
    description: str = ""
    source: str = ""
    yaw: YawProfile
    heave: HeaveProfile
    sensors: SensorProfile = SensorProfile()
    current: CurrentProfile = CurrentProfile()
    param_defaults: dict[str, float] = Field(default_factory=dict)
    """Vehicle-specific parameter defaults (like ArduPilot SITL frame defaults), e.g. IPD_* gains."""


def _check_drag(model: DragModel, k_lin: float, k_quad: float, axis: str) -> None:
    if model == "linear" and k_quad != 0.0:
        raise ValueError(f"{axis}: model 'linear' (paper eq. 1) must have zero quadratic drag")
    if model == "quadratic" and k_lin != 0.0:
        raise ValueError(f"{axis}: model 'quadratic' (paper eq. 2) must have zero linear drag")


def profile_dirs() -> list[Path]:
    """Where profile names are looked up: $SELFOSC_SIM_PROFILES, then the project's params/sim/."""
    dirs: list[Path] = []
    env = os.environ.get(PROFILE_DIR_ENV)
    if env:
        dirs.append(Path(env))
    dirs.append(Path(str(resources.files("selfosc_params") / "sim")))  # params/sim/, installed with the package
    return dirs


def resolve_profile(name_or_path: str) -> Path:
    """A path (anything with a separator or ending in .toml) or a profile name in :func:`profile_dirs`."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or os.sep in name_or_path or "/" in name_or_path:
        if not candidate.is_file():
            raise ProfileError(f"profile file not found: {candidate}")
        return candidate
    for d in profile_dirs():
        p = d / f"{name_or_path}.toml"
        if p.is_file():
            return p
    known = sorted({p.stem for d in profile_dirs() if d.is_dir() for p in d.glob("*.toml")})
    raise ProfileError(f"unknown profile {name_or_path!r}; known: {', '.join(known) or 'none'}")


def load_profile(name_or_path: str) -> VehicleProfile:
    """Load and validate a profile; ProfileError names the file and the offending key."""
    path = resolve_profile(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ProfileError(f"{path}: {exc}") from exc
    try:
        profile = VehicleProfile.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"]) or "<top>"
            lines.append(f"{path}: key '{key}': {err['msg']}")
        raise ProfileError("\n".join(lines)) from exc
    for key, value in profile.param_defaults.items():
        if not math.isfinite(value):
            raise ProfileError(f"{path}: key 'param_defaults.{key}': not a finite number")
    return profile
