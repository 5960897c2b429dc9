"""Writing parameters to a vehicle without ever leaving it half-written.

A backup of every parameter to be touched goes to a new file first (never overwritten); each write is verified
by its PARAM_VALUE echo; a failure puts back everything already attempted; ``restore_backup`` is the way back.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from selfosc_mav.errors import LinkError, ParameterError
from selfosc_mav.files import write_new
from selfosc_mav.link.base import Axis, VehicleLink
from selfosc_mav.paramfile import format_params

log = logging.getLogger(__name__)


def backup_parameters(link: VehicleLink, names: list[str], out_dir: Path, vehicle: str, axis: Axis) -> Path:
    """Read every parameter about to be written and save them to a new file (never overwritten)."""
    values = {name: link.read_param(name) for name in names}
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    text = format_params(values, header=f"selfosc-mav backup of {vehicle} {axis} parameters, {stamp}\n"
                                        f"restore with: selfosc-mav restore <this file>")
    return write_new(out_dir / f"backup-{vehicle}-{axis}-{stamp}.parm", text)


def write_verified(link: VehicleLink, params: Mapping[str, float], backup: Mapping[str, float]) -> dict[str, float]:
    """Write each parameter with read-back verification; on any failure put back what was changed.

    The parameter whose write failed is put back too: a PARAM_SET whose echo was lost may still have been
    applied. Returns the values the vehicle stored. Raises ParameterError (after the rollback) naming the
    parameter; an interruption (Ctrl-C, SIGTERM) rolls back the same way and is re-raised.
    """
    written: dict[str, float] = {}
    attempted: list[str] = []
    try:
        for name, value in params.items():
            attempted.append(name)
            written[name] = link.write_param(name, value)
    except BaseException as exc:
        restored, failed = [], []
        for name in attempted:
            try:
                link.write_param(name, backup[name])
                restored.append(name)
            except (ParameterError, LinkError) as again:
                failed.append(f"{name} ({again})")
        detail = f"restored {', '.join(restored) or 'nothing'} from the backup"
        if failed:
            detail += f"; COULD NOT restore {', '.join(failed)} — use selfosc-mav restore"
        if isinstance(exc, ParameterError | LinkError):
            raise ParameterError(f"{exc}; {detail}") from exc
        log.error("interrupted while writing parameters: %s", detail)
        raise
    return written


def read_back(link: VehicleLink, params: Mapping[str, float]) -> tuple[dict[str, float], bool]:
    """Read every parameter again and compare within float32 precision."""
    values = {name: link.read_param(name) for name in params}
    same = all(np.float32(values[n]) == np.float32(v) for n, v in params.items())
    return values, same


def restore_backup(link: VehicleLink, backup: Mapping[str, float]) -> dict[str, float]:
    """Write a backup's values back, verified (ParameterError names what could not be restored)."""
    stored: dict[str, float] = {}
    failed: list[str] = []
    for name, value in backup.items():
        try:
            stored[name] = link.write_param(name, value)
        except ParameterError as exc:
            failed.append(f"{name}: {exc}")
    if failed:
        raise ParameterError("could not restore " + "; ".join(failed))
    return stored
