"""Atomic file writes (a reader never sees half a file, and a backup is never overwritten), and reading a text
file with an error that names it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from selfosc_mav.errors import ConfigError


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of ``path``; ConfigError naming ``what`` (e.g. "backup") and the file when it cannot be read."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path} is not text ({exc.reason})") from exc


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same folder, fsync, then rename over it."""
    tmp = _write_temp(path, text)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def write_new(path: Path, text: str) -> Path:
    """Write ``text`` to a file that must not exist yet; if it does, pick ``name-1``, ``name-2`` ...

    Used for backups: an existing backup is the only record of a vehicle's original values, so it is never
    replaced. The content is written to a temporary file first and linked into place atomically.
    """
    tmp = _write_temp(path, text)
    try:
        candidate, n = path, 0
        while True:
            try:
                os.link(tmp, candidate)  # fails if candidate exists: no overwrite, no race
                break
            except FileExistsError:
                n += 1
                candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return candidate


def _write_temp(path: Path, text: str) -> Path:
    """``text`` in a new, fsynced temporary file beside ``path`` (same file system, so rename/link is atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(name)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
