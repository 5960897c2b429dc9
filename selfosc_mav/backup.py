"""Parameter backups that say which vehicle they came from, and their all-or-nothing restore.

A backup is a parameter file MAVProxy (``param load``) and Mission Planner read as it is: ``NAME VALUE`` lines,
with a header of ``# key: value`` comment lines (comments to those tools) recording the vehicle it was read
from and what it was made for::

    # selfosc-mav parameter backup
    # restore with: selfosc-mav restore <this file>
    # format: selfosc-mav-backup/1
    # created_utc: 2026-12-16T15:20:00Z
    # vehicle_sysid: 1
    # vehicle_compid: 1
    # vehicle_mav_type: 12
    # vehicle_autopilot: 3
    # vehicle_firmware: 4.5.7          (only when the link knows it)
    # dialect: ipd
    # axis: yaw
    # profile: falcon
    IPD_YAW_KI 0.0500000007
    ...

:func:`read_backup` reads one back (identity None for a plain ``NAME VALUE`` file). :func:`plan_restore` checks a
backup against the connected vehicle (identity, dialect, every name present) and reads the current values, and
:func:`apply_restore` writes the changed ones all-or-nothing (a failed write puts back every value already
changed). Backups are never overwritten (:func:`selfosc_mav.files.write_new`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from selfosc_mav.design.dialects import DIALECT_PROBES
from selfosc_mav.errors import ConfigError, LinkError, ParameterError
from selfosc_mav.files import read_text, write_new
from selfosc_mav.link.base import VehicleIdentity, VehicleLink
from selfosc_mav.link.params import param_presence, values_match
from selfosc_mav.paramfile import format_params, parse_params
from selfosc_mav.writeback import READ_DEADLINE_S, read_back, read_values, write_verified

log = logging.getLogger(__name__)

BACKUP_FORMAT = "selfosc-mav-backup/1"

#: Header keys → Backup / BackupIdentity fields.
_IDENTITY_KEYS = {
    "vehicle_sysid": "system_id",
    "vehicle_compid": "component_id",
    "vehicle_mav_type": "mav_type",
    "vehicle_autopilot": "autopilot",
    "vehicle_firmware": "firmware",
}
_INFO_KEYS = {"format": "format", "created_utc": "created_utc", "dialect": "dialect", "axis": "axis",
              "profile": "profile", "made_for": "made_for"}
_HEADER = re.compile(r"^#\s*([a-z][a-z_]*):\s*(.*?)\s*$")
_FILE_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]|^\.+")

#: MAV_TYPE / MAV_AUTOPILOT names for messages (the ones an ArduSub setup shows; others by number).
_MAV_TYPES = {1: "FIXED_WING", 2: "QUADROTOR", 6: "GCS", 10: "GROUND_ROVER", 12: "SUBMARINE"}
_AUTOPILOTS = {0: "GENERIC", 3: "ARDUPILOTMEGA", 8: "INVALID", 12: "PX4"}

#: Seconds to decide whether the vehicle has each parameter of a backup (no answer → ParameterTimeoutError).
PRESENCE_TIMEOUT_S = 10.0


class BackupIdentity(BaseModel):
    """The vehicle a backup was read from, as its HEARTBEAT (and AUTOPILOT_VERSION, if known) said."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    system_id: int = Field(ge=1, le=255)
    component_id: int = Field(ge=0, le=255)
    mav_type: int = Field(ge=0, le=255)
    autopilot: int = Field(ge=0, le=255)
    firmware: str | None = None

    @classmethod
    def of(cls, identity: VehicleIdentity) -> BackupIdentity:
        """From a link's :class:`VehicleIdentity` (which records no firmware version: the header leaves it out)."""
        return cls(system_id=identity.system_id, component_id=identity.component_id, mav_type=identity.mav_type,
                   autopilot=identity.autopilot)

    def describe(self) -> str:
        """``system 1 component 1, MAV_TYPE 12 (SUBMARINE), autopilot 3 (ARDUPILOTMEGA)``."""
        text = (f"system {self.system_id} component {self.component_id}, MAV_TYPE {self.mav_type}"
                f"{_named(_MAV_TYPES, self.mav_type)}, autopilot {self.autopilot}{_named(_AUTOPILOTS, self.autopilot)}")
        return text + (f", firmware {self.firmware}" if self.firmware else "")


class Backup(BaseModel):
    """A parameter file as :func:`read_backup` found it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    path: Path
    values: dict[str, float]
    """Parameter values in file order."""
    identity: BackupIdentity | None = None
    """The vehicle it came from; None for a plain ``NAME VALUE`` file (no selfosc-mav header)."""
    dialect: str | None = None
    axis: str | None = None
    profile: str | None = None
    created_utc: str | None = None
    made_for: str | None = None
    format: str | None = None


def format_backup(values: Mapping[str, float], identity: BackupIdentity, *, dialect: str | None,
                  axis: str | None, profile: str | None, made_for: str | None = None,
                  created_utc: str | None = None) -> str:
    """Text of a backup: the ``# key: value`` header, then ``NAME VALUE`` lines (see the module docstring)."""
    created = created_utc or datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = ["selfosc-mav parameter backup", "restore with: selfosc-mav restore <this file>",
             f"format: {BACKUP_FORMAT}", f"created_utc: {created}",
             f"vehicle_sysid: {identity.system_id}", f"vehicle_compid: {identity.component_id}",
             f"vehicle_mav_type: {identity.mav_type}", f"vehicle_autopilot: {identity.autopilot}"]
    if identity.firmware:
        lines.append(f"vehicle_firmware: {_one_line(identity.firmware)}")
    for key, value in (("dialect", dialect), ("axis", axis), ("profile", profile), ("made_for", made_for)):
        if value:
            lines.append(f"{key}: {_one_line(value)}")
    return format_params(values, header="\n".join(lines))


def write_backup(values: Mapping[str, float], out_dir: Path, identity: BackupIdentity, *, dialect: str | None,
                 axis: str | None, profile: str | None, made_for: str | None = None,
                 prefix: str = "backup") -> Path:
    """Save ``values`` as a new backup file ``<prefix>-<profile>-<axis>-<time>.parm`` in ``out_dir`` (never
    overwriting one: an existing name gets ``-1``, ``-2`` ...). Returns its path."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    # the profile and axis may come from a backup's header (any text): only safe characters reach the file name
    parts = [prefix] + [_FILE_UNSAFE.sub("_", p)[:64] for p in (profile, axis) if p] + [stamp]
    text = format_backup(values, identity, dialect=dialect, axis=axis, profile=profile, made_for=made_for)
    return write_new(out_dir / ("-".join(parts) + ".parm"), text)


def backup_parameters(link: VehicleLink, names: list[str], out_dir: Path, vehicle: str, axis: str,
                      dialect: str, deadline_s: float = READ_DEADLINE_S) -> Path:
    """Read every parameter about to be written and save them, with the vehicle's identity, to a new file.

    Parameters
    ----------
    link : VehicleLink
        The connected vehicle (its :attr:`~VehicleLink.identity` goes into the header).
    names : list of str
        Parameters to save, in write order.
    out_dir : Path
        Folder of the backup (created if needed).
    vehicle : str
        Profile name (file name and ``profile`` header key).
    axis : str
        ``yaw`` or ``heave``.
    dialect : str
        Parameter dialect the names belong to (``ipd``, ``ardusub-4.6``, ``ardusub-4.7``).
    deadline_s : float
        How long each name may take to answer [s] before the backup gives up (nothing saved, nothing to write).

    Returns
    -------
    Path
        The new file ``backup-<vehicle>-<axis>-<time>.parm``.

    Raises
    ------
    ParameterTimeoutError, ParameterMissingError
        A parameter could not be read: no answer within ``deadline_s``, or no such parameter (nothing saved).
    """
    values = read_values(link, names, deadline_s=deadline_s, what="backup")
    return write_backup(values, out_dir, BackupIdentity.of(link.identity), dialect=dialect, axis=axis,
                        profile=vehicle, made_for=f"tune {axis}")


def read_backup(path: Path) -> Backup:
    """Read a backup (or any ``NAME VALUE`` parameter file).

    Raises
    ------
    ConfigError
        The file cannot be read, a line is not ``NAME VALUE`` with a finite value, a name is repeated, it has
        no parameters, or its header is malformed (the message names the file, and the line or key).
    """
    text = read_text(path, "backup")
    values = parse_params(text, str(path))
    if not values:
        raise ConfigError(f"backup {path} has no parameters")
    header: dict[str, tuple[str, int]] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        match = _HEADER.match(raw.strip())
        if match is None:
            continue
        key, value = match.groups()
        if key not in _IDENTITY_KEYS and key not in _INFO_KEYS:
            continue  # someone's own comment that happens to look like "key: value"
        if key in header:
            raise ConfigError(f"{path}:{number}: header key {key!r} is given twice")
        header[key] = (value, number)
    identity: BackupIdentity | None = None
    if any(k in header for k in _IDENTITY_KEYS):
        missing = [k for k in _IDENTITY_KEYS if k != "vehicle_firmware" and k not in header]
        if missing:
            raise ConfigError(f"backup {path}: the vehicle identity header lacks {', '.join(missing)}")
        fields: dict[str, Any] = {}
        for key, field in _IDENTITY_KEYS.items():
            if key not in header:
                continue
            value, number = header[key]
            fields[field] = value if field == "firmware" else _header_int(path, number, key, value)
        try:
            identity = BackupIdentity.model_validate(fields)
        except ValidationError as exc:
            keys = {f: k for k, f in _IDENTITY_KEYS.items()}
            bad = "; ".join(f"{keys.get(str(e['loc'][0]), e['loc'][0])} {e.get('input')!r}: {e['msg']}"
                            for e in exc.errors())
            raise ConfigError(f"backup {path}: bad vehicle identity header ({bad})") from None
    info = {_INFO_KEYS[k]: v for k, (v, _) in header.items() if k in _INFO_KEYS}
    return Backup(path=path, values=values, identity=identity, **info)


# -- restore ---------------------------------------------------------------------------------------------------


class RestoreRow(BaseModel):
    """One parameter of a restore: its value on the vehicle now and in the file."""

    model_config = ConfigDict(frozen=True)

    name: str
    current: float
    target: float
    changed: bool


class RestorePlan(BaseModel):
    """What a restore would do: checked against the vehicle, nothing written yet."""

    model_config = ConfigDict(frozen=True)

    backup: Backup
    vehicle: BackupIdentity
    rows: list[RestoreRow]

    @property
    def changed(self) -> dict[str, float]:
        """Parameters whose value differs (float32), with the value in the file."""
        return {r.name: r.target for r in self.rows if r.changed}

    @property
    def current(self) -> dict[str, float]:
        """Every parameter of the file with the value the vehicle has now."""
        return {r.name: r.current for r in self.rows}


def check_identity(backup: Backup, vehicle: BackupIdentity, force: bool) -> None:
    """Refuse a backup made on another vehicle, and a plain file without ``force``.

    A match needs the same system id, MAV_TYPE and autopilot (the component id and firmware may differ: a
    firmware update keeps the parameters). ``force`` only allows a file *without* identity; a mismatch is
    always refused.

    Raises
    ------
    ConfigError
        Naming the file and both identities.
    """
    if backup.identity is None:
        if not force:
            raise ConfigError(
                f"backup {backup.path} does not say which vehicle it came from (no selfosc-mav identity header); "
                "pass --force to restore it to this vehicle anyway"
            )
        log.warning("restoring %s without a vehicle identity (--force)", backup.path)
        return
    mine = backup.identity
    different = [what for what, a, b in (("system id", mine.system_id, vehicle.system_id),
                                         ("MAV_TYPE", mine.mav_type, vehicle.mav_type),
                                         ("autopilot", mine.autopilot, vehicle.autopilot)) if a != b]
    if different:
        raise ConfigError(
            f"backup {backup.path} is of another vehicle ({', '.join(different)} differ): it was read from "
            f"{mine.describe()}, the connected vehicle is {vehicle.describe()}; nothing written"
        )
    if mine.firmware and vehicle.firmware and mine.firmware != vehicle.firmware:
        log.warning("backup %s was made on firmware %s, the vehicle runs %s", backup.path, mine.firmware,
                    vehicle.firmware)


def plan_restore(link: VehicleLink, backup: Backup, force: bool = False,
                 timeout_s: float = PRESENCE_TIMEOUT_S) -> RestorePlan:
    """Check ``backup`` against the connected vehicle and read the current value of each of its parameters.

    In order: the identity (:func:`check_identity`); the dialect (a backup of ``ipd`` gains needs a vehicle
    with IPD_* parameters, ``ardusub-4.7`` one with the master names); every name present on the vehicle;
    then the current values. Nothing is written.

    Raises
    ------
    ConfigError
        Identity or dialect mismatch, or names the vehicle does not have (all of them listed).
    ParameterTimeoutError
        Whether the vehicle has a parameter could not be decided (no answer within ``timeout_s``).
    ParameterError
        A current value could not be read.
    """
    vehicle = BackupIdentity.of(link.identity)
    check_identity(backup, vehicle, force)
    probe = dict((d, n) for n, d in DIALECT_PROBES).get(backup.dialect or "")
    names = list(backup.values)
    asked = names + ([probe] if probe is not None and probe not in backup.values else [])
    present = param_presence(link, asked, timeout_s)
    if probe is not None and not present[probe]:
        raise ConfigError(
            f"backup {backup.path} holds {backup.dialect} parameters but the vehicle has no {probe} "
            f"(it does not use the {backup.dialect} dialect); nothing written"
        )
    missing = [n for n in names if not present[n]]
    if missing:
        raise ConfigError(
            f"backup {backup.path}: the vehicle has no parameter {', '.join(missing)}; nothing written "
            "(a restore writes all of a file or none of it)"
        )
    rows = []
    for name, target in backup.values.items():
        current = link.read_param(name)
        rows.append(RestoreRow(name=name, current=current, target=target, changed=not values_match(target, current)))
    return RestorePlan(backup=backup, vehicle=vehicle, rows=rows)


def apply_restore(link: VehicleLink, plan: RestorePlan, read_deadline_s: float = READ_DEADLINE_S) -> dict[str, float]:
    """Write the changed parameters of ``plan``, all or nothing; returns the values the vehicle stored.

    The read-back asks each name again until ``read_deadline_s`` [s] (a lost answer is not a failure).

    Each write is verified by its echo; a failure puts back every value already changed (the failed one too:
    its echo may have been the thing lost) and raises. After the writes everything is read back once more; a
    difference puts the plan's current values back as well.

    Raises
    ------
    ParameterError
        A write or the read-back failed; the message says what was put back.
    """
    changed = plan.changed
    if not changed:
        return {}
    current = plan.current
    stored = write_verified(link, changed, current)  # a failed write puts back what it changed, then raises
    try:
        values, same = read_back(link, changed, deadline_s=read_deadline_s)
    except BaseException as exc:  # no read-back (or Ctrl-C during it): all or nothing, so put back
        detail = _put_back(link, changed, current)
        if isinstance(exc, ParameterError | LinkError):
            raise ParameterError(f"the read-back after writing failed ({exc}); {detail}") from exc
        log.error("interrupted during the read-back: %s", detail)
        raise
    if not same:
        differ = ", ".join(f"{n} {values[n]:.9g} (wrote {v:.9g})" for n, v in changed.items()
                           if not values_match(v, values[n]))
        raise ParameterError(f"read-back differs ({differ}); {_put_back(link, changed, current)}")
    return stored


def _put_back(link: VehicleLink, changed: Mapping[str, float], current: Mapping[str, float]) -> str:
    """Write the previous value of every changed parameter again; says what happened (never raises ParameterError)."""
    try:
        write_verified(link, {n: current[n] for n in changed}, current)
    except (ParameterError, LinkError) as exc:
        return f"putting the previous values back failed: {exc}"
    return "the previous values were put back"


def _header_int(path: Path, number: int, key: str, value: str) -> int:
    try:
        return int(value.split()[0])
    except (ValueError, IndexError):
        raise ConfigError(f"{path}:{number}: header {key} {value!r} is not an integer") from None


def _named(names: Mapping[int, str], number: int) -> str:
    return f" ({names[number]})" if number in names else ""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
