"""Every run in the out folder, this service's and earlier ones' and the command line's, read from disk.

Two layouts: a run of the service has its folder ``<out>/<id>/`` with its ``run.json``
(:data:`~selfosc_mav.service.runs.RUN_FILE`); a run of ``tune-yaw`` / ``tune-depth --out <out>`` leaves
``<out>/<axis>-<stamp>.report.json`` and its records, plot and tuned file beside it (id ``<axis>-<stamp>``;
its backup is the one the report names). A run's files are only those found this way: a download names one
of them by its file name, so no other path can be reached (:func:`run_file`).

Backups are the ``*.parm`` files in the out folder and one level below, named by their path relative to it
(``yaw-20261216T201500Z/backup-bluerov2_heavy-yaw-20261216T201530Z.parm``); tuned files are not backups.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from selfosc_mav.backup import read_backup
from selfosc_mav.errors import ConfigError
from selfosc_mav.service.runs import RUN_FILE, VERDICT_EXIT, read_report, report_verdict, run_summary

__all__ = ["RunFile", "backup_path", "list_backups", "list_runs", "run_detail", "run_file", "run_files"]

log = logging.getLogger(__name__)

_REPORT = ".report.json"


@dataclass(frozen=True)
class RunFile:
    """One downloadable file of a run."""

    name: str
    kind: str
    """``report``, ``plot``, ``record``, ``journal``, ``backup``, ``tuned`` or ``file``."""
    path: Path


def _kind(name: str) -> str:
    if name.endswith(_REPORT):
        return "report"
    if name.endswith(".png"):
        return "plot"
    if name.endswith(".record.json"):
        return "record"
    if name.endswith(".record.jsonl"):
        return "journal"
    if name.endswith(".tuned.parm"):
        return "tuned"
    if name.endswith(".parm"):
        return "backup"
    return "file"


def _mtime_utc(path: Path) -> str:
    return datetime.fromtimestamp(path.stat().st_mtime, UTC).isoformat(timespec="seconds")


def _cli_reports(out_dir: Path) -> dict[str, Path]:
    """The reports of command-line runs directly in ``out_dir``, by run id."""
    if not out_dir.is_dir():
        return {}
    return {p.name.removesuffix(_REPORT): p for p in out_dir.glob(f"*{_REPORT}") if p.is_file()}


def _service_runs(out_dir: Path) -> dict[str, Path]:
    """The folders of service runs, by run id."""
    if not out_dir.is_dir():
        return {}
    return {p.parent.name: p.parent for p in out_dir.glob(f"*/{RUN_FILE}") if p.is_file()}


def _cli_row(run_id: str, path: Path) -> dict[str, Any]:
    report = read_report(path)
    verdict = report_verdict(report) if report is not None else None
    exit_, summary = run_summary(report, verdict) if report is not None else ("error", "report unreadable")
    axis = str(report.get("axis")) if report is not None else run_id.split("-")[0]
    return {"id": run_id, "axis": "depth" if axis == "heave" else axis, "state": "done" if report else "failed",
            "started_utc": report.get("started_utc") if report else None, "finished_utc": _mtime_utc(path),
            "exit": exit_, "verdict": None if verdict is None else verdict.value,
            "exit_code": None if verdict is None else VERDICT_EXIT[verdict], "summary": summary}


def _service_row(folder: Path) -> dict[str, Any] | None:
    data = read_report(folder / RUN_FILE)
    if data is None:
        return None
    row = {k: data.get(k) for k in ("id", "axis", "state", "started_utc", "finished_utc", "exit", "verdict",
                                    "exit_code", "summary")}
    row["id"] = folder.name
    if row["state"] not in ("done", "failed", "stopped"):
        row["state"] = "failed"  # an earlier service process ended during the run (this one has it in memory)
        row["exit"] = row["exit"] or "interrupted"
        row["summary"] = row["summary"] or "the service stopped during this run"
    return row


def list_runs(out_dir: Path, live: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Every run, newest first; ``live`` holds this process's runs (their state in memory wins)."""
    rows: dict[str, dict[str, Any]] = {}
    for run_id, path in _cli_reports(out_dir).items():
        rows[run_id] = _cli_row(run_id, path)
    for run_id, folder in _service_runs(out_dir).items():
        row = _service_row(folder)
        if row is not None:
            rows[run_id] = row
    rows.update(live)
    return sorted(rows.values(), key=lambda r: (r.get("started_utc") or "", r["id"]), reverse=True)


def run_files(out_dir: Path, run_id: str) -> list[RunFile] | None:
    """The files of run ``run_id`` (None: no such run)."""
    folder = _service_runs(out_dir).get(run_id)
    if folder is not None:
        paths = [p for p in folder.iterdir() if p.is_file() and p.name != RUN_FILE and not p.name.startswith(".")]
    else:
        report_path = _cli_reports(out_dir).get(run_id)
        if report_path is None:
            return None
        paths = [p for p in out_dir.glob(f"{run_id}*") if p.is_file() and _belongs(p.name, run_id)]
        report = read_report(report_path)
        if report is not None and report.get("backup"):
            backup = out_dir / Path(str(report["backup"])).name
            if backup.is_file():
                paths.append(backup)
    order = ["report", "plot", "tuned", "backup", "record", "journal", "file"]
    files = [RunFile(p.name, _kind(p.name), p) for p in paths]
    return sorted(files, key=lambda f: (order.index(f.kind), f.name))


def _belongs(name: str, run_id: str) -> bool:
    """Whether ``name`` is a file of the command-line run ``run_id`` (``<id>.png``, ``<id>-exp1.record.json``...),
    not of a later run whose id starts the same."""
    rest = name[len(run_id):]
    return rest.startswith(".") or rest.startswith("-exp")


def run_file(out_dir: Path, run_id: str, name: str) -> Path | None:
    """The path of file ``name`` of run ``run_id``, only if the run produced it (else None)."""
    for f in run_files(out_dir, run_id) or []:
        if f.name == name:
            return f.path
    return None


def run_detail(out_dir: Path, run_id: str) -> dict[str, Any] | None:
    """``GET /api/runs/{id}`` of a run on disk (None: no such run)."""
    folder = _service_runs(out_dir).get(run_id)
    cli = _cli_reports(out_dir).get(run_id)
    if folder is None and cli is None:
        return None
    if folder is not None:
        row = _service_row(folder) or {"id": run_id}
        data = read_report(folder / RUN_FILE) or {}
        reports = sorted(folder.glob(f"*{_REPORT}"))
        report = read_report(reports[-1]) if reports else None
        notes, error = data.get("notes") or [], data.get("error")
    else:
        assert cli is not None
        row = _cli_row(run_id, cli)
        report = read_report(cli)
        notes, error = (report.get("notes") or [] if report else []), None
    return {**row, "report": report, "notes": notes, "error": error}


def backup_path(out_dir: Path, name: str) -> Path | None:
    """The ``*.parm`` file ``name`` (a path relative to ``out_dir``, as :func:`list_backups` names them), only
    if it is one of them (else None: nothing else can be reached)."""
    for path in _parm_files(out_dir):
        if path.relative_to(out_dir).as_posix() == name:
            return path
    return None


def _parm_files(out_dir: Path) -> list[Path]:
    if not out_dir.is_dir():
        return []
    found = [*out_dir.glob("*.parm"), *out_dir.glob("*/*.parm")]
    return sorted(p for p in found if p.is_file() and not p.name.endswith(".tuned.parm"))


def list_backups(out_dir: Path) -> list[dict[str, Any]]:
    """The backups selfosc-mav made (a file with its identity header), newest first."""
    rows = []
    for path in _parm_files(out_dir):
        try:
            backup = read_backup(path)
        except ConfigError:
            continue
        if backup.identity is None:
            continue
        rows.append({"name": path.relative_to(out_dir).as_posix(), "axis": backup.axis,
                     "created_utc": backup.created_utc or _mtime_utc(path), "params": len(backup.values),
                     "dialect": backup.dialect, "profile": backup.profile, "made_for": backup.made_for,
                     "vehicle": backup.identity.describe()})
    return sorted(rows, key=lambda r: (r["created_utc"], r["name"]), reverse=True)
