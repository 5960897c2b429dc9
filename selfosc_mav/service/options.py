"""What ``POST /api/runs`` accepts: the tune commands' options, checked with the CLI's bounds.

:class:`RunOptions` has one field per option of ``tune-yaw`` / ``tune-depth`` that chooses what the run does
(the CLI's :class:`~selfosc_mav.cli_options.TuneCommandOptions` minus what only a terminal has: ``--quiet``,
``--json``, ``--out``, the connection options), under the CLI's names (``dry_run``, ``omega0``,
``verify_step`` ...) and in the CLI's units (degrees, metres of depth, milliseconds, Hz); unknown keys are
refused. :meth:`RunOptions.tune_options` turns them into the library's :class:`~selfosc_mav.tune.TuneOptions`
exactly as the CLI does. ``tests/service/test_options.py`` keeps the two field lists the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from selfosc_mav.axes import Axis, spec
from selfosc_mav.cli_options import EXTRA_DELAY_MAX_MS, NISE_THRESHOLD_MAX, check_verify_step
from selfosc_mav.config import OMEGA0_MAX_RAD_S, TELEMETRY_RATE_MAX_HZ, TELEMETRY_RATE_MIN_HZ, VehicleProfile
from selfosc_mav.enums import Estimator, Structure
from selfosc_mav.errors import ConfigError
from selfosc_mav.tune import TuneOptions

__all__ = ["AXIS_NAMES", "RunOptions", "RunRequest", "describe_validation", "parse_axis"]

#: The axis names the API takes ("depth" as in tune-depth, "heave" as the library calls it).
AXIS_NAMES: dict[str, Axis] = {"yaw": Axis.YAW, "depth": Axis.HEAVE, "heave": Axis.HEAVE}


class RunOptions(BaseModel):
    """The options of one tune run (CLI names and units; None = the vehicle profile's default)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    dry_run: bool = False
    force: bool = False
    arm: bool = False
    verify: bool = False
    revert_on_fail: bool = False
    verify_step: float | None = Field(default=None, gt=0, description="deg (yaw) or m (depth)")
    nise_threshold: float = Field(default=0.05, gt=0, le=NISE_THRESHOLD_MAX, description="in (0, 10]")
    dialect: Literal["auto", "ipd", "ardusub-4.6", "ardusub-4.7"] | None = None
    model_function: Literal["bessel", "butterworth"] | None = None
    omega0: float | None = Field(default=None, gt=0, le=OMEGA0_MAX_RAD_S, description="rad/s, at most 100")
    structure: Structure | Literal["auto"] = "auto"
    extra_delay_ms: float = Field(default=0.0, ge=0, le=EXTRA_DELAY_MAX_MS, description="ms, 0 to 2000")
    estimator: Estimator = Estimator.REFINED
    telemetry_rate: float | None = Field(default=None, ge=TELEMETRY_RATE_MIN_HZ, le=TELEMETRY_RATE_MAX_HZ,
                                         description="Hz, 1 to 1000")

    def tune_options(self, axis: Axis, out_dir: Path, profile: VehicleProfile) -> TuneOptions:
        """The library's options for a run on ``axis`` into ``out_dir``, as ``tune-yaw``/``tune-depth`` builds
        them; the verification step is checked against the profile's envelope first (ConfigError)."""
        check_verify_step(axis, self.verify_step, self.verify, profile)
        s = spec(axis)
        return TuneOptions(
            axis=axis, out_dir=out_dir, dry_run=self.dry_run, force=self.force, verify=self.verify,
            revert_on_fail=self.revert_on_fail, arm=self.arm, dialect=self.dialect,
            model_function=self.model_function, omega0_rad_s=self.omega0, structure=self.structure,
            extra_delay_s=self.extra_delay_ms / 1000.0,
            verify_step=s.from_display(self.verify_step) if self.verify_step is not None else None,
            nise_threshold=self.nise_threshold, estimator=self.estimator, telemetry_rate_hz=self.telemetry_rate,
        )  # fmt: skip


class RunRequest(BaseModel):
    """The body of ``POST /api/runs``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    axis: str
    options: RunOptions = RunOptions()


def parse_axis(name: str) -> Axis:
    """The axis of an API name ("yaw", "depth"); ConfigError naming the value otherwise."""
    try:
        return AXIS_NAMES[name]
    except KeyError:
        raise ConfigError(f"unknown axis {name!r}: use \"yaw\" or \"depth\"") from None


def describe_validation(exc: ValidationError) -> str:
    """One clause per bad value, naming it as the request spelled it: ``options.omega0 -1: must be greater
    than 0 (rad/s, at most 100)``; an unknown key: ``options.gain: unknown option``."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "body"
        if err["type"] == "extra_forbidden":
            parts.append(f"{where}: unknown option")
            continue
        value = err.get("input")
        shown = f" {value!r}" if not isinstance(value, dict) else ""
        msg = str(err["msg"]).replace("Input should be", "must be")
        field = RunOptions.model_fields.get(str(err["loc"][-1])) if err["loc"] else None
        hint = f" ({field.description})" if field is not None and field.description else ""
        parts.append(f"{where}{shown}: {msg}{hint}")
    return "; ".join(parts)
