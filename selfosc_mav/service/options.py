"""What ``POST /api/runs`` accepts: the tune commands' options, checked with the CLI's bounds.

:class:`RunOptions` has one field per option of ``tune-yaw`` / ``tune-depth`` that chooses what the run does
(the CLI's :class:`~selfosc_mav.cli_options.TuneCommandOptions` minus what only a terminal has: ``--quiet``,
``--json``, ``--out``, the connection options), under the CLI's names (``dry_run``, ``omega0``,
``verify_step`` ...) and in the CLI's units (degrees, metres of depth, milliseconds, Hz); unknown keys are
refused. The model is built from the CLI's own fields (one definition of every bound and default);
:meth:`RunOptionsBase.tune_options` turns them into the library's :class:`~selfosc_mav.tune.TuneOptions`
exactly as the CLI does (``tests/service/test_options.py`` holds the two to the same values).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, create_model

from selfosc_mav.axes import Axis, spec
from selfosc_mav.cli_options import GlobalOptions, TuneCommandOptions, check_verify_step
from selfosc_mav.config import VehicleProfile
from selfosc_mav.errors import ConfigError
from selfosc_mav.tune import TuneOptions

__all__ = ["AXIS_NAMES", "RUN_FIELDS", "RunOptions", "RunOptionsBase", "describe_validation", "parse_axis",
           "parse_request"]

#: The axis names the API takes ("depth" as in tune-depth, "heave" as the library calls it).
AXIS_NAMES: dict[str, Axis] = {"yaw": Axis.YAW, "depth": Axis.HEAVE, "heave": Axis.HEAVE}


#: What only a terminal has: the progress line, the extra JSON copy, the out folder (the service has its own).
CLI_ONLY = frozenset({"quiet", "json_path", "out"})
#: The tune commands' option fields the API takes (the connection options are the service's, not a run's).
RUN_FIELDS = tuple(name for name in TuneCommandOptions.model_fields
                   if name not in GlobalOptions.model_fields and name not in CLI_ONLY)


class RunOptionsBase(BaseModel):
    """The options of one tune run (CLI names and units; None = the vehicle profile's default): the fields are
    those of :class:`~selfosc_mav.cli_options.TuneCommandOptions` (:data:`RunOptions`)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    def tune_options(self, axis: Axis, out_dir: Path, profile: VehicleProfile) -> TuneOptions:
        """The library's options for a run on ``axis`` into ``out_dir``, as ``tune-yaw``/``tune-depth`` builds
        them; the verification step is checked against the profile's envelope first (ConfigError)."""
        o = self.model_dump()
        check_verify_step(axis, o["verify_step"], o["verify"], profile)
        step = spec(axis).from_display(o["verify_step"]) if o["verify_step"] is not None else None
        return TuneOptions(
            axis=axis, out_dir=out_dir, dry_run=o["dry_run"], force=o["force"], verify=o["verify"],
            revert_on_fail=o["revert_on_fail"], arm=o["arm"], dialect=o["dialect"],
            model_function=o["model_function"], omega0_rad_s=o["omega0"], structure=o["structure"],
            extra_delay_s=o["extra_delay_ms"] / 1000.0, verify_step=step, nise_threshold=o["nise_threshold"],
            estimator=o["estimator"], telemetry_rate_hz=o["telemetry_rate"],
        )  # fmt: skip


#: The run options: the tune commands' fields, bounds and defaults themselves (one definition, the CLI's).
_CLI_FIELDS = TuneCommandOptions.model_fields
_FIELDS: dict[str, Any] = {name: (_CLI_FIELDS[name].annotation, _CLI_FIELDS[name]) for name in RUN_FIELDS}
RunOptions: type[RunOptionsBase] = create_model("RunOptions", __base__=RunOptionsBase, **_FIELDS)

#: The keys of the body of ``POST /api/runs``.
REQUEST_KEYS = ("axis", "options")


def parse_request(body: Any) -> tuple[Axis, RunOptionsBase]:
    """The axis and options of a ``POST /api/runs`` body ``{"axis": "yaw"|"depth", "options": {...}}``.

    Raises ConfigError naming the bad key or value (unknown keys, a bad axis, an option out of its bounds).
    """
    if not isinstance(body, dict):
        raise ConfigError('the body must be {"axis": "yaw" or "depth", "options": {...}}')
    unknown = [key for key in body if key not in REQUEST_KEYS]
    if unknown:
        raise ConfigError("; ".join(f"{key}: unknown option" for key in unknown))
    axis = parse_axis(body.get("axis"))
    options = body.get("options") or {}
    if not isinstance(options, dict):
        raise ConfigError(f"options {options!r}: must be an object of tune options")
    try:
        return axis, RunOptions.model_validate(options)
    except ValidationError as exc:
        raise ConfigError(describe_validation(exc, "options.")) from None


def parse_axis(name: Any) -> Axis:
    """The axis of an API name ("yaw", "depth"); ConfigError naming the value otherwise."""
    if isinstance(name, str) and name in AXIS_NAMES:
        return AXIS_NAMES[name]
    raise ConfigError(f"axis {name!r}: unknown axis, use \"yaw\" or \"depth\"")


def describe_validation(exc: ValidationError, prefix: str = "") -> str:
    """One clause per bad value, naming it as the request spelled it: ``options.omega0 -1: must be greater
    than 0 (rad/s, at most 100)``; an unknown key: ``options.gain: unknown option``."""
    clauses: dict[str, tuple[list[str], str]] = {}  # "options.omega0 'fast'" → (complaints, hint)
    for err in exc.errors():
        loc = [str(p) for p in err["loc"]]
        if err["type"] == "extra_forbidden":
            clauses[f"{prefix}{'.'.join(loc)}: unknown option"] = ([], "")
            continue
        # a union field (omega0: a number or "auto") adds each member's name to loc: the request spells the
        # field names alone, and the members' complaints become one clause ("must be a number or 'auto'")
        names = [p for p in loc if p in RunOptions.model_fields or p in ("options", "axis")]
        value = err.get("input")
        key = prefix + ".".join(names or loc) + (f" {value!r}" if not isinstance(value, dict) else "")
        field = RunOptions.model_fields.get(names[-1]) if names else None
        hint = f" ({field.description})" if field is not None and field.description else ""
        msgs, _ = clauses.setdefault(key, ([], hint))
        msg = str(err["msg"]).replace("Input should be", "must be")
        msgs.append(msg if not msgs else msg.removeprefix("must be "))
    return "; ".join(f"{key}: {' or '.join(msgs)}{hint}" if msgs else key for key, (msgs, hint) in clauses.items())
