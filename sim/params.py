"""The vehicle's parameter table (ArduSub ≤ 4.6 names, plus the native IPD_* of docs/contracts.md).

:func:`param_table` selects what a firmware serves: ``--autopilot ardusub`` drops IPD_*, ``--firmware 4.7``
renames to master names and units (the code keeps using the ≤ 4.6 names; :class:`ParamStore` resolves them).

Values live as Python floats; each parameter has a MAVLink type (INT8/INT16/INT32/REAL32) and a range.
Integer parameters are set through a C-style cast from float (truncation toward zero), as ArduPilot does.
Values explicitly set are persisted (like the vehicle's EEPROM) to a ``NAME VALUE`` file written atomically
(temp file, fsync, rename); loading that file on start keeps tuned gains across restarts.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import struct
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

# MAV_PARAM_TYPE values
INT8 = 2
INT16 = 4
INT32 = 6
REAL32 = 9

_INT_RANGE = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2147483648, 2147483647)}


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (≤ 16 chars), MAVLink type, default, allowed range (values are clamped)."""

    name: str
    ptype: int
    default: float
    lo: float = -1e9
    hi: float = 1e9
    doc: str = ""


def _defs() -> list[ParamDef]:
    d: list[ParamDef] = [
        ParamDef("SYSID_THISMAV", INT16, 1, 1, 255, "this vehicle's MAVLink system id"),
        ParamDef("SYSID_MYGCS", INT16, 255, 1, 255, "system id accepted for RC override / MANUAL_CONTROL"),
        ParamDef("FORMAT_VERSION", INT16, 1, 0, 255, "parameter storage format"),
        ParamDef("FRAME_CONFIG", INT8, 1, 0, 7, "1 = vectored (BlueROV2)"),
        ParamDef("ARMING_CHECK", INT32, 0, 0, 1e6, "simulated pre-arm checks: none fail"),
        ParamDef("FS_GCS_ENABLE", INT8, 2, 0, 4, "0 off, 1 warn, 2 disarm, 3 ALT_HOLD, 4 SURFACE"),
        ParamDef("FS_GCS_TIMEOUT", REAL32, 5.0, 0.1, 120, "s without GCS heartbeat/input before failsafe"),
        ParamDef("RC_OVERRIDE_TIME", REAL32, 3.0, -1, 120, "s an RC override stays valid; 0 disables, -1 forever"),
        ParamDef("RC_OPTIONS", INT32, 0, 0, 1e6, "bit 1 (2): ignore MAVLink overrides"),
        ParamDef("MAV_OPTIONS", INT16, 0, 0, 32767, "bit 0 (1): accept MAVLink only from the GCS system id"),
        ParamDef("ACRO_YAW_P", REAL32, 3.375, 1, 10, "yaw stick scale; MANUAL yaw = norm(ch4)*ACRO_YAW_P/3.375"),
        ParamDef("PILOT_SPEED_UP", INT16, 200, 20, 500, "cm/s"),  # ArduSub default (traces params/ dump)
        ParamDef("PILOT_SPEED_DN", INT16, 0, 0, 500, "cm/s, 0 = PILOT_SPEED_UP"),
        ParamDef("PILOT_ACCEL_Z", INT16, 200, 50, 500, "cm/s/s"),  # ArduSub default (traces params/ dump)
        ParamDef("THR_DZ", INT16, 100, 0, 300, "throttle dead zone in ALT_HOLD (control_in units)"),
        ParamDef("SURFACE_DEPTH", REAL32, -10.0, -100, 0, "cm"),
        ParamDef("JS_GAIN_DEFAULT", REAL32, 0.5, 0.1, 1.0, "MANUAL_CONTROL pilot gain"),
        ParamDef("JS_GAIN_MAX", REAL32, 1.0, 0.2, 1.0, ""),
        ParamDef("JS_GAIN_MIN", REAL32, 0.25, 0.1, 0.8, ""),
        ParamDef("JS_GAIN_STEPS", INT8, 4, 1, 10, ""),
        ParamDef("JS_THR_GAIN", REAL32, 1.0, 0.5, 4.0, "MANUAL_CONTROL throttle gain"),
        ParamDef("MOT_PWM_MIN", INT16, 1100, 0, 2000, "µs"),
        ParamDef("MOT_PWM_MAX", INT16, 1900, 0, 2200, "µs"),
        ParamDef("MOT_THST_HOVER", REAL32, 0.5, 0.5, 0.5, "forced to 0.5 in ArduSub"),
    ]
    rcmap = [("RCMAP_PITCH", 1), ("RCMAP_ROLL", 2), ("RCMAP_THROTTLE", 3), ("RCMAP_YAW", 4),
             ("RCMAP_FORWARD", 5), ("RCMAP_LATERAL", 6)]  # fmt: skip
    d += [ParamDef(n, INT8, v, 1, 8, "RC channel of this axis") for n, v in rcmap]
    for ch in range(1, 9):
        dz = 40 if ch == 4 else (30 if ch in (1, 2, 3, 5, 6) else 0)
        d += [
            ParamDef(f"RC{ch}_MIN", INT16, 1100, 800, 2200, "µs"),
            ParamDef(f"RC{ch}_TRIM", INT16, 1500, 800, 2200, "µs"),
            ParamDef(f"RC{ch}_MAX", INT16, 1900, 800, 2200, "µs"),
            ParamDef(f"RC{ch}_DZ", INT16, dz, 0, 200, "µs"),
        ]
    streams = [("RAW_SENS", 2), ("EXT_STAT", 2), ("RC_CHAN", 2), ("RAW_CTRL", 0), ("POSITION", 3),
               ("EXTRA1", 10), ("EXTRA2", 10), ("EXTRA3", 3), ("PARAMS", 0)]  # fmt: skip
    d += [ParamDef(f"SR0_{n}", INT16, v, 0, 400, "Hz") for n, v in streams]
    # ArduSub attitude controller (reference §6.2), served for tuners; used by --autopilot ardusub.
    atc = [("ATC_ANG_YAW_P", 6.0), ("ATC_RAT_YAW_P", 0.18), ("ATC_RAT_YAW_I", 0.018), ("ATC_RAT_YAW_D", 0.0),
           ("ATC_RAT_YAW_FF", 0.0), ("ATC_RAT_YAW_IMAX", 0.222), ("ATC_RAT_YAW_FLTT", 5.0),
           ("ATC_RAT_YAW_FLTE", 0.0), ("ATC_RAT_YAW_FLTD", 5.0), ("ATC_ACCEL_Y_MAX", 110000.0),
           ("ATC_RATE_Y_MAX", 180.0), ("ATC_SLEW_YAW", 6000.0), ("ATC_INPUT_TC", 0.15),
           ("ATC_ANG_RLL_P", 6.0), ("ATC_ANG_PIT_P", 6.0),
           ("ATC_RAT_RLL_P", 0.135), ("ATC_RAT_RLL_I", 0.09), ("ATC_RAT_RLL_D", 0.0036),
           ("ATC_RAT_RLL_IMAX", 0.444), ("ATC_RAT_PIT_P", 0.135), ("ATC_RAT_PIT_I", 0.09),
           ("ATC_RAT_PIT_D", 0.0036), ("ATC_RAT_PIT_IMAX", 0.444)]  # fmt: skip
    d += [ParamDef(n, REAL32, v, 0, 1e6) for n, v in atc]
    d.append(ParamDef("ATC_RATE_FF_ENAB", INT8, 1, 0, 1))
    # Depth controller, ≤4.6 names (cm units), reference §6.3.
    psc = [("PSC_POSZ_P", 3.0), ("PSC_VELZ_P", 8.0), ("PSC_VELZ_I", 0.0), ("PSC_VELZ_D", 0.0),
           ("PSC_VELZ_FF", 0.0), ("PSC_VELZ_IMAX", 1000.0), ("PSC_VELZ_FLTE", 5.0), ("PSC_VELZ_FLTD", 5.0),
           ("PSC_ACCZ_P", 0.5), ("PSC_ACCZ_I", 0.1), ("PSC_ACCZ_D", 0.0), ("PSC_ACCZ_IMAX", 100.0),
           ("PSC_ACCZ_FLTT", 0.0), ("PSC_ACCZ_FLTE", 20.0), ("PSC_ACCZ_FLTD", 0.0), ("PSC_JERK_Z", 50.0)]  # fmt: skip
    d += [ParamDef(n, REAL32, v, 0, 1e6) for n, v in psc]
    # Native I-PD hold controller (docs/contracts.md), normalized command units.
    d.append(ParamDef("IPD_ENABLE", INT8, 1, 0, 1, "1: hold modes use the I-PD law; 0: ArduSub cascade"))
    ipd = [("KI", 0.05, "1/(unit·s)"), ("KP", 0.3, "1/unit"), ("KD", 0.2, "s/unit"),
           ("KNL", 0.0, "s²/unit²"), ("RLIM", 0.0, "unit/s, 0 = no limit"), ("FF", 0.0, "normalized")]  # fmt: skip
    # Thruster-map compensation (docs/contracts.md): u = map⁻¹(v); the defaults are the identity (linear map).
    thrust = [("TDZ", 0.0, 0.0, 0.5, "dead band, normalized command (25 µs of 400 µs = 0.0625)"),
              ("TEXP", 1.0, 0.1, 4.0, "force ∝ |u|^TEXP past the dead band (1 linear, 2 T200-like)"),
              ("TREV", 1.0, 0.1, 2.0, "reverse force / forward force at the same |u|")]  # fmt: skip
    for axis, defaults in (("YAW", (0.05, 0.3, 0.2)), ("Z", (0.05, 0.4, 0.4))):
        for i, (suffix, default, unit) in enumerate(ipd):
            value = defaults[i] if i < 3 else default
            lo = 0.0 if suffix == "RLIM" else (-1.0 if suffix == "FF" else -1e6)
            hi = 1.0 if suffix == "FF" else 1e6
            d.append(ParamDef(f"IPD_{axis}_{suffix}", REAL32, value, lo, hi, unit))
        d += [ParamDef(f"IPD_{axis}_{suffix}", REAL32, v, lo, hi, doc) for suffix, v, lo, hi, doc in thrust]
    for p in d:
        assert len(p.name) <= 16, p.name
    return d


PARAM_DEFS: tuple[ParamDef, ...] = tuple(_defs())

#: Master (4.7-dev) renames of ≤ 4.6 parameters: old name → (new name, value factor) (reference "Version caveat",
#: §6.3: PSC_D_ACC_* = PSC_ACCZ_* × 0.1; IMAX permille → throttle; cm → m).
RENAMES_47: dict[str, tuple[str, float]] = {
    "SYSID_THISMAV": ("MAV_SYSID", 1.0),
    "SYSID_MYGCS": ("MAV_GCS_SYSID", 1.0),
    "PSC_POSZ_P": ("PSC_D_POS_P", 1.0),
    "PSC_VELZ_P": ("PSC_D_VEL_P", 1.0),
    "PSC_VELZ_I": ("PSC_D_VEL_I", 1.0),
    "PSC_VELZ_D": ("PSC_D_VEL_D", 1.0),
    "PSC_VELZ_FF": ("PSC_D_VEL_FF", 1.0),
    "PSC_VELZ_IMAX": ("PSC_D_VEL_IMAX", 0.01),
    "PSC_VELZ_FLTE": ("PSC_D_VEL_FLTE", 1.0),
    "PSC_VELZ_FLTD": ("PSC_D_VEL_FLTD", 1.0),
    "PSC_ACCZ_P": ("PSC_D_ACC_P", 0.1),
    "PSC_ACCZ_I": ("PSC_D_ACC_I", 0.1),
    "PSC_ACCZ_D": ("PSC_D_ACC_D", 0.1),
    "PSC_ACCZ_IMAX": ("PSC_D_ACC_IMAX", 0.001),
    "PSC_ACCZ_FLTT": ("PSC_D_ACC_FLTT", 1.0),
    "PSC_ACCZ_FLTE": ("PSC_D_ACC_FLTE", 1.0),
    "PSC_ACCZ_FLTD": ("PSC_D_ACC_FLTD", 1.0),
    "PSC_JERK_Z": ("PSC_D_JERK", 0.01),
}


@dataclass(frozen=True)
class ParamTable:
    """The parameters one simulated firmware serves.

    ``aliases`` maps the ≤ 4.6 name the simulator's code uses to the name on the wire (master renames);
    ``scale`` the factor from a ≤ 4.6 value to the served one; ``dropped`` names absent from this firmware.
    """

    defs: tuple[ParamDef, ...]
    aliases: Mapping[str, str]
    scale: Mapping[str, float]
    dropped: frozenset[str]


def param_table(autopilot: str = "ipd", firmware: str = "4.6") -> ParamTable:
    """Parameter table for ``--autopilot`` / ``--firmware``.

    ``ardusub`` serves no IPD_* parameters (a stock ArduSub has none); firmware ``4.7`` serves master names
    (MAV_SYSID, MAV_GCS_SYSID, MAV1_* stream rates, PSC_D_*) with master units.
    """
    if firmware not in ("4.6", "4.7"):
        raise ValueError(f"unknown firmware era {firmware!r}; use 4.6 or 4.7")
    defs = list(PARAM_DEFS)
    dropped: set[str] = set()
    if autopilot == "ardusub":
        dropped = {p.name for p in defs if p.name.startswith("IPD_")}
        defs = [p for p in defs if p.name not in dropped]
    aliases: dict[str, str] = {}
    scale: dict[str, float] = {}
    if firmware == "4.7":
        renamed = []
        for p in defs:
            new, factor = RENAMES_47.get(p.name, (None, 1.0))
            if new is None and p.name.startswith("SR0_"):
                new = "MAV1_" + p.name[4:]
            if new is None:
                renamed.append(p)
                continue
            aliases[p.name] = new
            scale[p.name] = factor
            renamed.append(ParamDef(new, p.ptype, p.default * factor, p.lo * factor, p.hi * factor, p.doc))
        defs = renamed
    return ParamTable(tuple(defs), aliases, scale, frozenset(dropped))


def coerce(pdef: ParamDef, value: float) -> float:
    """The value actually stored for ``value``: clamped to range, C-cast for integer types."""
    v = min(max(value, pdef.lo), pdef.hi)
    if pdef.ptype in _INT_RANGE:
        lo, hi = _INT_RANGE[pdef.ptype]
        v = float(min(max(math.trunc(v), lo), hi))
    else:
        # float32 storage, as the vehicle has it
        v = struct.unpack("<f", struct.pack("<f", v))[0]
    return v


def read_parm_file(path: Path) -> dict[str, float]:
    """Parse a MAVProxy/Mission Planner parameter file (``NAME VALUE`` or ``NAME,VALUE``; # comments)."""
    out: dict[str, float] = {}
    for lineno, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < 2:
            log.warning("%s:%d: ignored malformed line %r", path, lineno, raw)
            continue
        try:
            value = float(parts[1])
        except ValueError:
            log.warning("%s:%d: ignored non-numeric value %r", path, lineno, raw)
            continue
        out[parts[0]] = value
    return out


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically: temp file in the same directory, fsync, rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def format_parm(values: Mapping[str, float], defs: Iterable[ParamDef]) -> str:
    """``NAME VALUE`` lines in table order, integers without a decimal point."""
    lines = []
    for p in defs:
        if p.name in values:
            v = values[p.name]
            lines.append(f"{p.name} {int(v)}" if p.ptype != REAL32 else f"{p.name} {v:.9g}")
    return "\n".join(lines) + "\n"


class ParamStore:
    """Parameter values by name and index; persistence of explicitly set values.

    Parameters
    ----------
    overrides : mapping
        Vehicle-specific defaults (profile ``param_defaults``), applied over the table.
    path : Path or None
        Parameter file: loaded on start if it exists, rewritten atomically after every accepted set.
    """

    def __init__(
        self, overrides: Mapping[str, float] | None = None, path: Path | None = None, table: ParamTable | None = None
    ) -> None:
        table = table if table is not None else param_table()
        self.defs = table.defs
        self.aliases = dict(table.aliases)
        self._canonical = {v: k for k, v in self.aliases.items()}
        self.by_name = {p.name: p for p in self.defs}
        self.index = {p.name: i for i, p in enumerate(self.defs)}
        self.values: dict[str, float] = {}
        self.defaults: dict[str, float] = {}
        for p in self.defs:
            self.defaults[p.name] = coerce(p, p.default)
        for name, value in (overrides or {}).items():
            if name in table.dropped:
                log.info("profile param_defaults: %s not served by this firmware, ignored", name)
                continue
            served = self.aliases.get(name, name)
            if served not in self.by_name:
                raise KeyError(f"profile param_defaults: unknown parameter {name!r}")
            self.defaults[served] = coerce(self.by_name[served], value * table.scale.get(name, 1.0))
        self.values.update(self.defaults)
        self.saved: dict[str, float] = {}
        self.path = path
        self.ignored_from_file: list[str] = []
        if path is not None and path.exists():
            for name, value in read_parm_file(path).items():
                pdef = self.by_name.get(name)
                if pdef is None or not math.isfinite(value):
                    self.ignored_from_file.append(name)
                    continue
                self.values[name] = self.saved[name] = coerce(pdef, value)

    def __len__(self) -> int:
        return len(self.defs)

    def __getitem__(self, name: str) -> float:
        return self.values[self.aliases.get(name, name)]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self.aliases.get(name, name) in self.values

    def canonical(self, name: str) -> str:
        """The ≤ 4.6 name the simulator's code uses for a served name (itself when not renamed)."""
        return self._canonical.get(name, name)

    def get_int(self, name: str) -> int:
        return int(self.values[self.aliases.get(name, name)])

    def set(self, name: str, value: float, persist: bool = True) -> float | None:
        """Store ``value`` (coerced); returns the stored value, or None for unknown names / non-finite values."""
        name = self.aliases.get(name, name)
        pdef = self.by_name.get(name)
        if pdef is None or not math.isfinite(value):
            return None
        stored = coerce(pdef, value)
        self.values[name] = stored
        if persist:
            self.saved[name] = stored
            self.save()
        return stored

    def save(self) -> None:
        if self.path is None:
            return
        write_atomic(
            self.path, "# selfosc-sim saved parameters (explicitly set values)\n" + format_parm(self.saved, self.defs)
        )


def defaults_parm_text() -> str:
    """The default table as a parameter file (what params/sim-defaults.parm contains)."""
    head = (
        "# selfosc-sim default parameters (generated: python3 -m sim --dump-defaults).\n"
        "# ArduSub <= 4.6 names and Sub defaults, plus the native I-PD hold gains IPD_* (docs/contracts.md).\n"
        "# A profile's [param_defaults] table and --params-file values are applied on top.\n"
    )
    return head + format_parm({p.name: coerce(p, p.default) for p in PARAM_DEFS}, PARAM_DEFS)
