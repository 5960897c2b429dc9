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

:func:`read_backup` reads one back (identity None for a plain ``NAME VALUE`` file); putting one back is
:mod:`selfosc_mav.restore`. Backups are never overwritten (:func:`selfosc_mav.files.write_new`).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from selfosc_mav.errors import ConfigError
from selfosc_mav.files import read_text, write_new
from selfosc_mav.link.base import VehicleIdentity, VehicleLink
from selfosc_mav.paramfile import format_params, parse_params
from selfosc_mav.writeback import READ_DEADLINE_S, read_values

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


def _header_int(path: Path, number: int, key: str, value: str) -> int:
    try:
        return int(value.split()[0])
    except (ValueError, IndexError):
        raise ConfigError(f"{path}:{number}: header {key} {value!r} is not an integer") from None


def _named(names: Mapping[int, str], number: int) -> str:
    return f" ({names[number]})" if number in names else ""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())
