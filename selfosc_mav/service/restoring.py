"""``POST /api/restore``: a backup back onto the vehicle through the same checks and all-or-nothing write as
``selfosc-mav restore`` (:mod:`selfosc_mav.restore`), with the pre-restore backup saved first.

Every refusal comes before anything is written: a malformed file (:class:`RestoreRefused` 400), a file without
the selfosc-mav identity header (a foreign file: 422; the web page has no ``--force``), a backup of another
vehicle or dialect, or with a parameter the vehicle does not have (422).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from selfosc_mav.backup import read_backup, write_backup
from selfosc_mav.errors import ConfigError, SelfOscError
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.restore import apply_restore, plan_restore

__all__ = ["RestoreRefused", "restore_file"]


class RestoreRefused(SelfOscError):
    """A restore refused before anything was written; ``status`` is the HTTP status."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def check_file(path: Path, name: str) -> None:
    """Refuse a file that is not a selfosc-mav backup (before the link is asked for anything)."""
    try:
        backup = read_backup(path)
    except ConfigError as exc:
        raise RestoreRefused(400, f"backup {name} is malformed: {exc}; nothing written") from exc
    if backup.identity is None:
        raise RestoreRefused(422, f"backup {name} does not say which vehicle it came from (no selfosc-mav identity "
                                  "header): the web page restores only backups selfosc-mav made; nothing written")


def restore_file(link: VehicleLink, path: Path, name: str, out_dir: Path) -> dict[str, Any]:
    """Restore backup ``path`` (named ``name`` in the API, relative to ``out_dir``) to the vehicle of ``link``;
    what was written and read back. RestoreRefused (nothing written) for a file or vehicle that does not fit."""
    check_file(path, name)
    backup = read_backup(path)
    try:
        plan = plan_restore(link, backup)
    except ConfigError as exc:  # another vehicle, another dialect, a parameter the vehicle lacks
        raise RestoreRefused(422, str(exc)) from exc
    changed = plan.changed
    result: dict[str, Any] = {"backup": name, "vehicle": plan.vehicle.describe(),
                              "rows": [r.model_dump() for r in plan.rows], "written": {}, "readback": {},
                              "pre_restore_backup": None}
    if not changed:
        result["message"] = f"every parameter of {name} already has its value; nothing written"
        return result
    before = write_backup(plan.current, path.parent, plan.vehicle, dialect=backup.dialect, axis=backup.axis,
                          profile=backup.profile, made_for=f"restore of {path.name}", prefix="pre-restore")
    result["pre_restore_backup"] = before.relative_to(out_dir).as_posix()
    result["written"] = apply_restore(link, plan)  # all or nothing: a failure put back what it changed
    reads = link.read_params(list(backup.values))
    result["readback"] = reads.values
    result["message"] = (f"restored {len(plan.rows)} parameters from {name} ({len(changed)} written, each read back "
                         f"equal; {len(plan.rows) - len(changed)} already had their value)")
    return result
