"""Vehicle profiles for the companion: what it may know about a vehicle, never the simulator's physics.

A profile (``params/vehicles/<name>.toml``) gives the channel map, the full-scale moment/force if known (so
reports can show physical units), the safety envelope, the parameter dialect to write, the default relay
experiments and model function for each axis, and optionally the thrusters' published curve (``thrusters``).
Human-facing files use degrees for headings (keys ending in ``_deg``); everything is converted to radians on
load. Unknown keys are errors that name the key and file.

Every number must be finite (TOML's ``inf`` and ``nan`` are refused) and inside the documented range of its
key; the bounds are generous physical limits, there to refuse typos and nonsense before a vehicle moves.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from selfosc_mav.axes import Axis
from selfosc_mav.errors import ConfigError

Dialect = Literal["auto", "ipd", "ardusub-4.6", "ardusub-4.7"]
ModelFunctionKind = Literal["bessel", "butterworth"]

#: The bundled vehicle profiles (params/vehicles/, installed as the data package selfosc_params).
PROFILE_DIR = Path(str(resources.files("selfosc_params") / "vehicles"))

#: Upper bound of a model function frequency ω0 [rad/s] (profile ``omega0_rad_s`` and ``--omega0``): far above any
#: hold loop an underwater vehicle's thrusters can follow (the paper's vehicles use 0.8-1.5 rad/s).
OMEGA0_MAX_RAD_S = 100.0
#: Upper bound of ``max_duration_s`` [s].
MAX_DURATION_LIMIT_S = 3600.0
#: Deepest depth a profile may name [m] (full ocean depth).
MAX_DEPTH_LIMIT_M = 11000.0
#: Range of a requested telemetry rate [Hz] (profile ``telemetry_rate_hz`` and ``--telemetry-rate``): below 1 Hz no
#: limit cycle of an underwater vehicle is resolved; above 1 kHz is beyond any autopilot's stream scheduler.
TELEMETRY_RATE_MIN_HZ = 1.0
TELEMETRY_RATE_MAX_HZ = 1000.0


class _Strict(BaseModel):
    # allow_inf_nan=False: ``max_duration_s = inf`` or ``omega0_rad_s = nan`` in a profile is an error naming the
    # key, not a run that never ends or a design that fails after both experiments.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class RelayExperimentSpec(_Strict):
    """One relay experiment: hysteresis x_a and relay output C.

    The hysteresis is in the axis's display unit (degrees for yaw, metres for heave). The relay output is
    given either normalized (``amplitude``, full stick = 1) or physical (``amplitude_physical``, N·m or N),
    the latter needing the axis's ``full_scale``.
    """

    hysteresis: float = Field(gt=0, le=90)
    """Hysteresis x_a [deg] (yaw) or [m] (heave); each axis checks it against its envelope."""
    amplitude: float | None = Field(default=None, gt=0, le=1)
    amplitude_physical: float | None = Field(default=None, gt=0, le=1e7)

    @model_validator(mode="after")
    def _one_amplitude(self) -> RelayExperimentSpec:
        if (self.amplitude is None) == (self.amplitude_physical is None):
            raise ValueError("give exactly one of 'amplitude' (normalized) or 'amplitude_physical' (N·m or N)")
        return self


class ThrusterCurve(_Strict):
    """A thruster curve the vehicle's maker publishes (``[yaw.thrusters]``, ``[heave.thrusters]``): command u →
    force f through a dead band about neutral, f ∝ u|u|^(p−1) past it, weaker in reverse, with a spin-up lag
    (:class:`selfosc_mav.ident.actuator.ThrusterMap`). The identification expresses the plant in this curve's
    force units (full forward command = 1) and checks the exponent against the experiments."""

    dead_band_us: float = Field(default=0.0, ge=0, lt=200)
    """ESC dead band about 1500 µs [µs]: no thrust for |pwm − 1500| at or below it (of the 400 µs half range)."""
    exponent: float = Field(default=1.0, gt=0, le=4)
    """p: thrust ∝ |u|^p past the dead band (1 linear, 2 quadratic)."""
    reverse_ratio: float = Field(default=1.0, gt=0, le=2)
    """Thrust in reverse relative to forward at the same |u|."""
    lag_s: float = Field(default=0.0, ge=0, le=5)
    """First-order spin-up lag of the thrust [s]."""


class AxisProfile(_Strict):
    """What the companion knows about one axis of a vehicle."""

    channel: int = Field(ge=1, le=18)
    full_scale: float | None = Field(default=None, gt=0, le=1e7)
    """Moment [N·m] (yaw) or force [N] (heave) at full command, if known."""
    experiments: list[RelayExperimentSpec] = Field(min_length=1, max_length=4)
    thrusters: ThrusterCurve | None = None
    """The thruster curve the maker publishes, if the profile declares one (None: measured, else linear)."""
    model_function: ModelFunctionKind = "bessel"
    omega0_rad_s: Annotated[float, Field(gt=0, le=OMEGA0_MAX_RAD_S)] | Literal["auto"]
    """Model function frequency [rad/s], or "auto": chosen for the identified plant (selfosc_mav.design.omega0)."""
    settle_s: float = Field(default=1.0, ge=0, le=600)
    """Seconds of settling before each relay experiment (at most 10 min)."""
    max_duration_s: float = Field(default=60.0, gt=0, le=MAX_DURATION_LIMIT_S)
    """Time limit of one relay experiment [s] (at most 1 h: the relay must not run unattended for longer)."""
    min_cycles: int = Field(default=4, ge=2, le=100)
    discard_cycles: int = Field(default=1, ge=0, le=20)
    steady_tol: float = Field(default=0.05, gt=0, lt=1)
    evidence_min_cycles: int | None = Field(default=2, ge=2, le=100)
    """Stop an experiment by evidence after this many analysed cycles (None: only when steady)."""
    chain_experiments: bool = True
    """Run the experiments one after the other in flight: the relay takes the next one's hysteresis and
    amplitude at a switch, with no release, neutral or settle between (issue 13's time target; the transient
    cycle is discarded). False: each experiment from rest, released and settled (depth: approached) again."""
    evidence_rel_std: float = Field(default=0.01, gt=0, lt=1)
    """Relative standard error of α̃ and the drags below which the evidence is enough."""
    max_cycles: int | None = Field(default=6, ge=2, le=1000)
    """Stop after this many analysed cycles (beyond the discarded ones) even without the evidence or a steady
    cycle: the refinement uses every sample, so more cycles add little (None: up to the time limit). The bound
    of 1000 is on the count only: max_duration_s is what keeps a relay from running on."""

    @model_validator(mode="after")
    def _physical_needs_full_scale(self) -> AxisProfile:
        for number, spec in enumerate(self.experiments, start=1):
            if spec.amplitude_physical is not None:
                if self.full_scale is None:
                    raise ValueError(f"experiment {number} gives amplitude_physical but the axis has no full_scale")
                if spec.amplitude_physical > self.full_scale:
                    raise ValueError(
                        f"experiment {number}: amplitude_physical {spec.amplitude_physical} exceeds "
                        f"full_scale {self.full_scale}"
                    )
        return self

    def hysteresis_si(self, spec: RelayExperimentSpec) -> float:
        """Hysteresis x_a in SI units (rad or m); the axis classes say which unit the file uses."""
        raise NotImplementedError

    def relay_amplitude(self, spec: RelayExperimentSpec) -> float:
        """Relay output C of ``spec`` in normalized command units."""
        if spec.amplitude is not None:
            return spec.amplitude
        assert spec.amplitude_physical is not None and self.full_scale is not None  # checked on load
        return spec.amplitude_physical / self.full_scale


class YawProfile(AxisProfile):
    """Yaw axis; hysteresis in degrees."""

    channel: int = Field(default=4, ge=1, le=18)
    max_excursion_deg: float = Field(default=90.0, gt=0, le=180)
    """Abort when the heading leaves the setpoint by more than this."""

    def hysteresis_si(self, spec: RelayExperimentSpec) -> float:
        """Hysteresis x_a [rad]."""
        return math.radians(spec.hysteresis)

    @property
    def max_excursion_rad(self) -> float:
        return math.radians(self.max_excursion_deg)


class HeaveProfile(AxisProfile):
    """Heave axis; hysteresis in metres. The safety envelope is in depth (down positive) [m]."""

    channel: int = Field(default=3, ge=1, le=18)
    min_depth_m: float = Field(default=0.5, ge=0, le=MAX_DEPTH_LIMIT_M)
    max_depth_m: float = Field(default=20.0, gt=0, le=MAX_DEPTH_LIMIT_M)
    setpoint_depth_m: float | None = Field(default=None, ge=0, le=MAX_DEPTH_LIMIT_M)
    """Depth the verification step starts at, and (``depth_start = "setpoint"``) the relay oscillates about;
    None = the depth found when the experiment starts."""
    max_cycles: int | None = Field(default=2, ge=2, le=1000)
    """As the axis's (AxisProfile.max_cycles), two by default on heave (issue 13: tune-depth <= 45 s): the heave
    periods of the bundled vehicles are 4.5-7 s, and at 20 Hz the per-cycle describing-function estimates of
    the slower one scatter by the sample interval (1-2 %, more than the evidence rule's 1 %), so without a cap
    the second experiment ran to the steady rule's four. Two cycles past the discarded one, 3-3.5 periods
    per experiment; the refinement fits the whole record (transient included). A drifting cycle still holds
    the stop (``extend_while_drifting``)."""
    depth_start: Literal["band", "setpoint"] = "band"
    """Where the relay oscillates. ``"band"`` (default, issue 13's time target): about the depth the vehicle is
    at when that is inside the envelope less the expected excursion, else the depth hold first takes it just
    inside that band; ``"setpoint"``: at ``setpoint_depth_m``, reached in the depth hold (ALT_HOLD) first."""

    @model_validator(mode="after")
    def _envelope(self) -> HeaveProfile:
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError(f"min_depth_m {self.min_depth_m} must be below max_depth_m {self.max_depth_m}")
        sp = self.setpoint_depth_m
        if sp is not None and not self.min_depth_m < sp < self.max_depth_m:
            raise ValueError(f"setpoint_depth_m {sp} is outside [{self.min_depth_m}, {self.max_depth_m}]")
        return self

    def hysteresis_si(self, spec: RelayExperimentSpec) -> float:
        """Hysteresis x_a [m]."""
        return spec.hysteresis


class LinkProfile(_Strict):
    """Telemetry and link-loss settings."""

    telemetry_rate_hz: float = Field(default=200.0, ge=TELEMETRY_RATE_MIN_HZ, le=TELEMETRY_RATE_MAX_HZ)
    min_rate_fraction: float = Field(default=0.8, gt=0, le=1)
    """Refuse to start when less than this fraction of the requested rate arrives."""
    link_timeout_s: float = Field(default=3.0, gt=0, le=60)
    """Abort when no heartbeat or telemetry came for this long [s] (at most 1 min)."""
    echo_rate_hz: float | None = Field(default=None, ge=0, le=1000)
    """RC_CHANNELS rate asked for during the relay, to time the command path from the override echo (about
    2.7 kB/s at 50 Hz: nothing on a network, a load on a 57600 baud telemetry radio); None (default): the
    telemetry rate, so the echo resolves each switch to one sample interval; 0: do not ask — which also turns
    off the pilot watch (the echo is how pilot input on the tuned channel is seen), with a warning in the log and
    the record; with the echo asked for, a vehicle that refuses RC_CHANNELS is refused (``no_echo``). A
    lock-step simulator makes a frame of every timestamped message, so a faster echo there stalls frames
    waiting for replies that only come with samples."""


class VehicleProfile(_Strict):
    """A vehicle as the companion sees it."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
    """Vehicle name; it becomes part of file names (backups, reports), hence letters, digits, ``_ . -``."""
    description: str = ""
    dialect: Dialect = "auto"
    link: LinkProfile = LinkProfile()
    yaw: YawProfile
    heave: HeaveProfile

    def for_axis(self, axis: str) -> YawProfile | HeaveProfile:
        """The profile section of ``axis`` (an :class:`selfosc_mav.axes.Axis` or its value)."""
        return self.yaw if Axis(axis) is Axis.YAW else self.heave


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    """Load a vehicle profile by bundled name (``falcon``) or by path to a TOML file.

    Raises
    ------
    ConfigError
        If the file is missing, not TOML, or does not validate; the message names the file and the key.
    """
    path = _resolve(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read vehicle profile {path}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"vehicle profile {path} is not valid TOML: {exc}") from exc
    try:
        return VehicleProfile.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"vehicle profile {path}: {_describe(exc)}") from exc


def bundled_profiles() -> list[str]:
    """Names of the profiles shipped in params/vehicles/."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def _resolve(name_or_path: str | Path) -> Path:
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        if not candidate.is_file():
            raise ConfigError(f"vehicle profile file {candidate} does not exist")
        return candidate
    bundled = PROFILE_DIR / f"{name_or_path}.toml"
    if not bundled.is_file():
        raise ConfigError(
            f"unknown vehicle profile {str(name_or_path)!r}: not a file, and not one of {bundled_profiles()}"
        )
    return bundled


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            parts.append(f"unknown key {key!r}")
        elif err["type"] == "value_error":  # a cross-key check: its message names the keys and values
            parts.append(f"{key}: {err['msg'].removeprefix('Value error, ')}")
        else:
            parts.append(f"{key}: {err['msg']} (got {err.get('input')!r})")
    return "; ".join(parts)
