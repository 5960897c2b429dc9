"""Every command-line value checked before anything is sent to a vehicle: one pydantic model per command.

argparse turns text into numbers (and refuses non-numbers and unknown choices); these models refuse what
argparse lets through: NaN and infinities, negative times, MAVLink ids outside 1..255, a telemetry rate no
vehicle sends, and so on. A refused value raises :class:`~selfosc_mav.errors.ConfigError` whose message names
the option as the user typed it (``--verify-step``) and the value, so the CLI exits 2 before connecting.

The bounds, all documented in the options' help and in the README:

==========================  ======================================================================
``--connect-timeout``       (0, 3600] s
``--baud``                  1 .. 10 000 000
``--sysid``                 1 .. 255 (MAVLink system id of the vehicle)
``--compid``                0 .. 255 (MAVLink component id)
``--source-system``         1 .. 255 (our system id; ArduSub takes RC override only from its GCS id)
``--verify-step``           > 0 and inside the profile's envelope: below ``yaw.max_excursion_deg`` [deg],
                            below ``heave.max_depth_m − heave.min_depth_m`` [m] (and from the setpoint
                            depth, when the profile has one, not beyond ``max_depth_m``)
``--nise-threshold``        (0, 10]; NISE 1 is a response no better than not moving at all
``--omega0``                (0, 100] rad/s, or ``auto`` (tune-yaw, tune-depth, analyze): chosen for the
                            identified plant (selfosc_mav.design.omega0)
``--extra-delay-ms``        [0, 2000] ms
``--telemetry-rate``        [1, 1000] Hz
``design --alpha``          > 0;  ``--k-lin`` >= 0;  ``--k-quad`` > 0;  ``--delta`` finite
``design --p-k``            (0, 1);  ``--p-alpha`` [0, 1)
==========================  ======================================================================
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from selfosc_mav.axes import AXES, Axis
from selfosc_mav.config import (
    OMEGA0_MAX_RAD_S,
    TELEMETRY_RATE_MAX_HZ,
    TELEMETRY_RATE_MIN_HZ,
    HeaveProfile,
    VehicleProfile,
    YawProfile,
)
from selfosc_mav.enums import Estimator, Structure
from selfosc_mav.errors import ConfigError

#: Upper bound of ``--connect-timeout`` [s].
CONNECT_TIMEOUT_MAX_S = 3600.0
#: Upper bound of ``--extra-delay-ms`` [ms]: a loop latency of 2 s is beyond any oscillation the relay makes.
EXTRA_DELAY_MAX_MS = 2000.0
#: Upper bound of ``--nise-threshold``.
NISE_THRESHOLD_MAX = 10.0
#: Default verification steps, in the units the user types (deg for yaw, m of depth for heave).
DEFAULT_VERIFY_STEP: dict[Axis, float] = {
    axis: round(s.to_display(s.default_verify_step_si), 9) for axis, s in AXES.items()
}


class _Options(BaseModel):
    """Base of the per-command models: the argparse namespace is validated as it is (extra keys ignored)."""

    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)

    #: Fields that are positional arguments, by the metavar the usage line shows.
    POSITIONALS: ClassVar[dict[str, str]] = {}

    @classmethod
    def option_name(cls, key: str) -> str:
        """The option as the user types it, from its argparse dest (a field name or alias): ``verify_step`` →
        ``--verify-step``; positionals by their metavar."""
        info = cls.model_fields.get(key)
        key = info.alias if info is not None and info.alias else key
        if key in cls.POSITIONALS:
            return cls.POSITIONALS[key]
        return "--" + key.replace("_", "-")

    @classmethod
    def field_of(cls, key: str) -> str:
        """The field validating argparse dest ``key`` (the field whose alias it is, or ``key`` itself)."""
        for name, info in cls.model_fields.items():
            if info.alias == key:
                return name
        return key


class GlobalOptions(_Options):
    """Options before the command, valid for every command (checked even where unused, so none is silently bad)."""

    connect: str | None = Field(default=None, min_length=1)
    baud: int = Field(default=115200, ge=1, le=10_000_000, description="serial baud rate")
    sysid: int | None = Field(default=None, ge=1, le=255, description="a MAVLink system id is 1..255")
    compid: int | None = Field(default=None, ge=0, le=255, description="a MAVLink component id is 0..255")
    source_system: int = Field(default=255, ge=1, le=255, description="a MAVLink system id is 1..255")
    connect_timeout: float = Field(default=15.0, gt=0, le=CONNECT_TIMEOUT_MAX_S, description="seconds, at most 3600")
    signing_key_file: Path | None = None
    profile: str = Field(default="bluerov2_heavy", min_length=1)
    verbose: int = Field(default=0, ge=0)


class DesignOptions(GlobalOptions):
    """``selfosc-mav design``."""

    alpha: float = Field(gt=0, description="inertia alpha, eq. (3)")
    k_lin: float | None = Field(default=None, ge=0, description="a drag cannot be negative")
    k_quad: float | None = Field(default=None, gt=0, description="quadratic drag, eq. (5)")
    delta: float | None = None
    structure: Structure
    controller: Structure | None = None
    model: Literal["bessel", "butterworth"] = "bessel"
    omega0: float = Field(gt=0, le=OMEGA0_MAX_RAD_S, description="rad/s, at most 100")
    p_k: float = Field(default=0.2, gt=0, lt=1, description="a relative error bound in (0, 1)")
    p_alpha: float = Field(default=0.1, ge=0, lt=1, description="a relative error bound in [0, 1)")
    negative_kd: Literal["allow", "clamp", "error"] = "allow"
    json_output: bool = Field(default=False, alias="json")

    @model_validator(mode="after")
    def _drags_for_the_structure(self) -> DesignOptions:
        # which drags each structure needs (paper eqs. 11-14): named as options, before design_ipd is reached
        needs = {Structure.LINEAR: ("k_lin",), Structure.NONLINEAR: ("k_quad",),
                 Structure.AFFINE: ("k_lin", "k_quad")}[self.structure]
        for name in needs:
            if getattr(self, name) is None:
                raise ConfigError(f"{self.option_name(name)} is required for --structure {self.structure} "
                                  f"({name}, the drag of the model)")
        return self


def omega0_arg(text: str) -> float | str:
    """argparse type of ``--omega0`` for tune-yaw, tune-depth and analyze: a number [rad/s] or ``auto``
    (the range is checked by the options model)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: a frequency in rad/s or 'auto'") from None


class _DesignChoices(GlobalOptions):
    """Options that tune-yaw, tune-depth and analyze share (model function, structure, estimator, delay)."""

    model_function: Literal["bessel", "butterworth"] | None = None
    omega0: Annotated[float, Field(gt=0, le=OMEGA0_MAX_RAD_S)] | Literal["auto"] | None = Field(
        default=None, description="rad/s, at most 100, or auto")
    structure: Structure | Literal["auto"] = "auto"
    extra_delay_ms: float = Field(default=0.0, ge=0, le=EXTRA_DELAY_MAX_MS, description="ms, 0 to 2000")
    estimator: Estimator = Estimator.REFINED
    json_path: Path | None = Field(default=None, alias="json")


class AnalyzeOptions(_DesignChoices):
    """``selfosc-mav analyze RECORD [RECORD ...]``."""

    POSITIONALS: ClassVar[dict[str, str]] = {"records": "RECORD"}

    records: list[Path] = Field(min_length=1, max_length=4, description="one to four records of one axis")


class TuneCommandOptions(_DesignChoices):
    """``selfosc-mav tune-yaw`` / ``tune-depth`` (the library's :class:`~selfosc_mav.tune.TuneOptions` is built
    from these after they passed)."""

    out: Path = Path("runs")
    dry_run: bool = False
    force: bool = False
    arm: bool = False
    verify: bool = False
    revert_on_fail: bool = False
    verify_step: float | None = Field(default=None, gt=0, description="deg (yaw) or m (depth)")
    nise_threshold: float = Field(default=0.05, gt=0, le=NISE_THRESHOLD_MAX, description="in (0, 10]")
    dialect: Literal["auto", "ipd", "ardusub-4.6", "ardusub-4.7"] | None = None
    telemetry_rate: float | None = Field(default=None, ge=TELEMETRY_RATE_MIN_HZ, le=TELEMETRY_RATE_MAX_HZ,
                                         description="Hz, 1 to 1000")
    quiet: bool = False


class RestoreOptions(GlobalOptions):
    """``selfosc-mav restore BACKUP``."""

    POSITIONALS: ClassVar[dict[str, str]] = {"backup": "BACKUP"}

    backup: Path
    dry_run: bool = False
    force: bool = False
    out: Path | None = None
    param_timeout: float = Field(default=10.0, gt=0, le=600, description="seconds, at most 600")


def validate_options(model: type[_Options], args: argparse.Namespace) -> _Options:
    """``args`` checked by ``model``; ConfigError naming the option and the value otherwise."""
    try:
        return model.model_validate(vars(args))
    except ValidationError as exc:
        raise ConfigError(describe_errors(model, exc)) from None


def describe_errors(model: type[_Options], exc: ValidationError) -> str:
    """One clause per bad value: ``--sysid -5: must be greater than or equal to 1 (a MAVLink system id is 1..255)``."""
    parts = []
    errors = exc.errors()
    # a number-or-"auto" option (--omega0) fails both branches of its union: the number's reason is the one to give
    numbers = {err["loc"][0] for err in errors if len(err["loc"]) > 1 and not str(err["loc"][1]).startswith("literal")}
    errors = [err for err in errors if not (len(err["loc"]) > 1 and str(err["loc"][1]).startswith("literal")
                                            and err["loc"][0] in numbers)]  # fmt: skip
    for err in errors:
        loc = err["loc"]
        if not loc:  # a model validator's ConfigError keeps its own message
            parts.append(str(err["msg"]).removeprefix("Value error, "))
            continue
        key = str(loc[0])
        name = model.option_name(key)
        value = _show(err.get("input"))
        msg = str(err["msg"]).replace("Input should be", "must be")
        info = model.model_fields.get(model.field_of(key))
        hint = f" ({info.description})" if info is not None and info.description else ""
        parts.append(f"{name} {value}: {msg}{hint}")
    return "; ".join(parts)


def _show(value: Any) -> str:
    if isinstance(value, float):
        return format(value, "g")
    if isinstance(value, list):
        return " ".join(map(str, value)) or "(none)"
    return str(value)


def check_verify_step(axis: Axis, step: float | None, verify: bool, profile: VehicleProfile) -> None:
    """Refuse a verification step the profile's envelope cannot hold, before connecting.

    Parameters
    ----------
    axis : Axis
    step : float or None
        ``--verify-step`` as typed: heading step [deg] or depth step [m, down]; None = the default (30 deg, 1 m),
        checked only when ``verify`` is set.
    verify : bool
        Whether ``--verify`` was given.
    profile : VehicleProfile

    Raises
    ------
    ConfigError
        Naming ``--verify-step``, its value and the profile key it conflicts with.
    """
    if step is None and not verify:
        return
    given = step is not None
    value = step if step is not None else DEFAULT_VERIFY_STEP[axis]
    what = f"--verify-step {value:g}" if given else f"the default --verify-step {value:g}"
    if not math.isfinite(value) or value <= 0:  # validated already; kept so this check stands alone
        raise ConfigError(f"{what}: must be a finite number > 0")
    yaw = profile.for_axis(axis)
    if isinstance(yaw, YawProfile):
        if value >= yaw.max_excursion_deg:
            raise ConfigError(
                f"{what} deg: a heading step must stay below the profile {profile.name!r} yaw.max_excursion_deg "
                f"{yaw.max_excursion_deg:g} deg" + ("" if given else "; pass a smaller --verify-step")
            )
        return
    heave: HeaveProfile = profile.heave
    width = heave.max_depth_m - heave.min_depth_m
    if value >= width:
        raise ConfigError(
            f"{what} m: a depth step cannot fit the profile {profile.name!r} depth envelope "
            f"[heave.min_depth_m {heave.min_depth_m:g}, heave.max_depth_m {heave.max_depth_m:g}] m "
            f"(it must be below {width:g} m)" + ("" if given else "; pass a smaller --verify-step")
        )
    sp = heave.setpoint_depth_m
    if sp is not None and sp + value > heave.max_depth_m:
        raise ConfigError(
            f"{what} m: the step goes down from the setpoint depth {sp:g} m to {sp + value:g} m, beyond the "
            f"profile {profile.name!r} heave.max_depth_m {heave.max_depth_m:g} m"
        )
