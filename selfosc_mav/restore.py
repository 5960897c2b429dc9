"""Putting a backup back on the vehicle it came from: checked first, then all or nothing, verified.

:func:`plan_restore` checks a backup (:mod:`selfosc_mav.backup`) against the connected vehicle (identity,
dialect, every name present) and reads the current values; :func:`apply_restore` writes the changed ones
all-or-nothing (a failed write puts back every value already changed), each verified by its echo, and reads
them all back.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

from pydantic import BaseModel, ConfigDict

from selfosc_mav.backup import Backup, BackupIdentity
from selfosc_mav.design.dialects import DIALECT_PROBES
from selfosc_mav.errors import ConfigError, LinkError, ParameterError
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.link.params import param_presence, values_match
from selfosc_mav.writeback import READ_DEADLINE_S, read_back, write_verified

log = logging.getLogger(__name__)

#: Seconds to decide whether the vehicle has each parameter of a backup (no answer → ParameterTimeoutError).
PRESENCE_TIMEOUT_S = 10.0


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
