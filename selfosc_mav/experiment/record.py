"""The raw record of one relay experiment, saved on every exit path so nothing measured is lost.

Two files per experiment:

* ``<name>.record.jsonl``, the *journal*, written while the experiment runs: append-only, one JSON object
  per line — a header with the plan and metadata, then one line per sample (``{"s": [t, value, rate, error,
  command]}``), per override echo (``{"e": [t, pwm]}``) and per change of a metadata field (``{"set":
  {...}}``). Lines are flushed in small batches (every :data:`JOURNAL_FLUSH_S` of wall time) and fsynced
  every :data:`JOURNAL_FSYNC_S`, so a SIGKILL or a crash loses at most the last fraction of a second (the
  operating system keeps what was flushed when the process dies; fsync covers a machine that dies).
* ``<name>.record.json``, the final record, written atomically when the experiment ends (any way but
  SIGKILL or a power cut). Once it is in place the journal is removed; a journal with no final record
  beside it is the trace of a killed run.

:class:`Recorder` fills a record and its journal together while the experiment runs. :meth:`RunRecord.load`
reads either file; ``selfosc-mav analyze RECORD`` redoes identification and design from
it offline.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from selfosc_mav.axes import Axis
from selfosc_mav.errors import ConfigError
from selfosc_mav.files import read_text, write_atomic
from selfosc_mav.link.rate_watch import RateEpisode

log = logging.getLogger(__name__)

Outcome = Literal["running", "complete", "aborted"]

JOURNAL_FORMAT = "selfosc-mav-record-journal/1"
#: Journal lines are handed to the operating system at least this often [s of wall time].
JOURNAL_FLUSH_S = 0.25
#: ... and forced to disk at least this often [s of wall time].
JOURNAL_FSYNC_S = 1.0
_SAMPLE_FIELDS = ("time_s", "value", "rate", "error", "command")


class RunRecord(BaseModel):
    """Everything one relay experiment measured and commanded, in SI units and radians.

    ``value`` is heading [rad] (yaw) or height [m], up positive (heave); ``error`` is what the relay saw,
    e = setpoint − value (heading errors wrapped to (−π, π]); ``command`` is the relay output actually sent,
    in normalized command units after PWM rounding. ``time_s`` is vehicle time.
    """

    model_config = ConfigDict(extra="forbid")

    format: Literal["selfosc-mav-record/1"] = "selfosc-mav-record/1"
    axis: Axis
    vehicle_system_id: int
    hysteresis: float = Field(gt=0)
    relay_amplitude: float = Field(gt=0)
    relay_offset: float = 0.0
    setpoint: float
    started_utc: str
    outcome: Outcome = "running"
    abort_reason: str | None = None
    message: str = ""
    telemetry_rate_hz: float | None = None
    relay_start_index: int = 0
    """Index of the first sample the relay acted on; samples before it are the settle phase."""
    time_s: list[float] = Field(default_factory=list)
    value: list[float] = Field(default_factory=list)
    rate: list[float] = Field(default_factory=list)
    error: list[float] = Field(default_factory=list)
    command: list[float] = Field(default_factory=list)
    echo_channel: int | None = None
    """RC channel whose RC_CHANNELS reports were recorded (the override echo); None if none were asked for."""
    echo_time_s: list[float] = Field(default_factory=list)
    """Vehicle time of each RC_CHANNELS report of ``echo_channel`` during the relay phase."""
    echo_pwm_us: list[int] = Field(default_factory=list)
    """The PWM [µs] each of those reports showed."""
    pilot_watch: bool | None = None
    """Whether the echo was checked for pilot input on the channel throughout (False: the experiment ran
    without it, see ``notes``; None: a record from before the check existed)."""
    release_confirmed: bool | None = None
    """Whether the vehicle confirmed the release of the override (RC_CHANNELS back at neutral); None: no
    release happened or the link cannot tell."""
    rate_episodes: list[RateEpisode] = Field(default_factory=list)
    """Stretches where the measurement message came too slowly (a router resetting stream rates, see
    :mod:`selfosc_mav.link.rate_watch`); empty in records from before the watch existed."""
    approach_s: float | None = None
    """Vehicle seconds the depth hold took to bring the vehicle to the setpoint before the experiment (None: no
    approach was needed, or a record from before it existed; :mod:`selfosc_mav.experiment.approach`)."""
    notes: list[str] = Field(default_factory=list)
    """Warnings the operator must see (e.g. pilot input not watched, release not confirmed)."""

    def append(self, time_s: float, value: float, rate: float, error: float, command: float) -> None:
        self.time_s.append(time_s)
        self.value.append(value)
        self.rate.append(rate)
        self.error.append(error)
        self.command.append(command)

    @property
    def relay_samples(self) -> int:
        return len(self.time_s) - self.relay_start_index

    def relay_duration_s(self) -> float:
        """Vehicle seconds from the first relay sample to the last."""
        if self.relay_samples < 2:
            return 0.0
        return self.time_s[-1] - self.time_s[self.relay_start_index]

    def mean_sample_interval_s(self) -> float:
        """Mean vehicle-time step between relay samples (0 when there are fewer than two)."""
        n = self.relay_samples
        return self.relay_duration_s() / (n - 1) if n >= 2 else 0.0

    def save(self, path: Path) -> Path:
        return write_atomic(path, self.model_dump_json(indent=None) + "\n")

    def metadata(self) -> dict[str, Any]:
        """Every field but the sample and echo arrays (the journal's header and ``set`` lines)."""
        return self.model_dump(mode="python", exclude={*_SAMPLE_FIELDS, "echo_time_s", "echo_pwm_us"})

    @classmethod
    def load(cls, path: Path) -> RunRecord:
        """Read a final record (``*.record.json``) or a journal (``*.record.jsonl``, see the module docstring).

        Raises
        ------
        ConfigError
            Naming the file and, where there is one, the line, field or sample index: a missing or unreadable
            file, text that is not a record, sample arrays of different lengths, a sample that is not a
            finite number, or vehicle time that does not increase. A journal's last line cut short (the run
            was killed while writing it) is ignored with a warning.
        """
        text = read_text(path, "run record")
        if path.suffix == ".jsonl" or text.startswith('{"journal"'):
            raw = _read_journal(path, text)
        else:
            try:
                raw = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"run record {path} is not JSON: {exc}") from exc
        if not isinstance(raw, dict):
            raise ConfigError(f"run record {path} is not a record (a JSON object)")
        if raw.get("setpoint", 0.0) is None:
            raw["setpoint"] = math.nan  # JSON has no NaN: an experiment stopped before it chose a setpoint
        try:
            record = cls.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            key = ".".join(str(p) for p in first["loc"])
            raise ConfigError(f"run record {path}: {key}: {first['msg']}") from exc
        record.check(str(path))
        return record

    def check(self, where: str) -> None:
        """ConfigError naming ``where`` and the index for unequal arrays, non-finite samples or time that
        does not increase."""
        lengths = {len(getattr(self, name)) for name in _SAMPLE_FIELDS}
        if len(lengths) != 1:
            raise ConfigError(f"run record {where}: sample arrays differ in length {sorted(lengths)}")
        for name in _SAMPLE_FIELDS:
            for i, x in enumerate(getattr(self, name)):
                if not math.isfinite(x):
                    raise ConfigError(f"run record {where}: {name}[{i}] is {x!r}, not a finite number")
        for i in range(1, len(self.time_s)):
            if self.time_s[i] <= self.time_s[i - 1]:
                raise ConfigError(
                    f"run record {where}: time_s[{i}] = {self.time_s[i]!r} s does not come after time_s[{i - 1}] "
                    f"= {self.time_s[i - 1]!r} s (vehicle time must increase)"
                )
        if len(self.echo_time_s) != len(self.echo_pwm_us):
            raise ConfigError(
                f"run record {where}: echo arrays differ in length "
                f"{sorted({len(self.echo_time_s), len(self.echo_pwm_us)})}"
            )
        for i, t in enumerate(self.echo_time_s):
            if not math.isfinite(t):
                raise ConfigError(f"run record {where}: echo_time_s[{i}] is {t!r}, not a finite number")
        if not 0 <= self.relay_start_index <= len(self.time_s):
            raise ConfigError(
                f"run record {where}: relay_start_index {self.relay_start_index} is outside the "
                f"{len(self.time_s)} samples"
            )


def journal_path(record_path: Path) -> Path:
    """The journal beside a final record: ``x.record.json`` → ``x.record.jsonl``."""
    return (
        record_path.with_name(record_path.name + "l")
        if record_path.suffix == ".json"
        else record_path.with_suffix(record_path.suffix + ".jsonl")
    )


def _read_journal(path: Path, text: str) -> dict[str, Any]:
    """The record a journal holds, as a dict for validation (see the module docstring)."""
    lines = text.split("\n")
    complete = text.endswith("\n")
    if complete:
        lines.pop()  # the empty string after the last newline
    if not lines or not lines[0].strip():
        raise ConfigError(f"run record {path}: empty journal (no header line)")
    raw: dict[str, Any] = {}
    arrays: dict[str, list[Any]] = {name: [] for name in (*_SAMPLE_FIELDS, "echo_time_s", "echo_pwm_us")}
    for number, line in enumerate(lines, start=1):
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            if number == len(lines) and not complete and number > 1:
                log.warning(
                    "run record %s: line %d was cut short (the run was killed while writing it); ignored", path, number
                )
                break
            raise ConfigError(f"run record {path}: line {number} is not JSON: {exc}") from exc
        if not isinstance(obj, dict) or len(obj) != 1:
            raise ConfigError(f"run record {path}: line {number} is not a journal entry (one-key JSON object)")
        ((kind, body),) = obj.items()
        if number == 1:
            if kind != "journal" or not isinstance(body, dict) or body.get("format") != JOURNAL_FORMAT:
                raise ConfigError(f"run record {path}: line 1 is not a {JOURNAL_FORMAT} header")
            raw.update(body.get("record", {}))
            continue
        if kind == "s":
            if not isinstance(body, list) or len(body) != len(_SAMPLE_FIELDS):
                raise ConfigError(
                    f"run record {path}: line {number}: a sample has {len(_SAMPLE_FIELDS)} numbers "
                    f"({', '.join(_SAMPLE_FIELDS)})"
                )
            for name, x in zip(_SAMPLE_FIELDS, body, strict=True):
                arrays[name].append(x)
        elif kind == "e":
            if not isinstance(body, list) or len(body) != 2:
                raise ConfigError(f"run record {path}: line {number}: an echo has 2 numbers (time_s, pwm_us)")
            arrays["echo_time_s"].append(body[0])
            arrays["echo_pwm_us"].append(body[1])
        elif kind == "set" and isinstance(body, dict):
            unknown = set(body) & set(arrays)
            if unknown:
                raise ConfigError(f"run record {path}: line {number} sets sample arrays {sorted(unknown)}")
            raw.update(body)
        else:
            raise ConfigError(f"run record {path}: line {number}: unknown journal entry {kind!r}")
    raw.update(arrays)
    return raw


class RecordJournal:
    """Append-only, crash-safe journal of a running experiment (module docstring).

    Never raises on write errors: a full disk or a vanished folder is logged once and the journal stops
    (the experiment must not fail because its journal cannot be written; the final record is tried anyway).

    Parameters
    ----------
    path : Path
        The journal file (``*.record.jsonl``); created (or truncated) with the header line at once.
    record : RunRecord
        The record being filled; its metadata make the header.
    clock : callable
        Monotonic clock [s] deciding when to flush (injectable for tests).
    """

    def __init__(self, path: Path, record: RunRecord, clock: Callable[[], float] = time.monotonic) -> None:
        self.path = path
        self._clock = clock
        self._handle: IO[str] | None = None
        self._pending: list[str] = []
        self.lines = 0
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._handle = open(path, "w", encoding="utf-8")  # noqa: SIM115 - kept open for the whole run
        except OSError as exc:
            log.error("cannot write the record journal %s: %s; the run is recorded only at its end", path, exc)
            return
        self._last_flush = self._last_fsync = clock()
        self._append({"journal": {"format": JOURNAL_FORMAT, "record": record.metadata()}})
        self.flush(fsync=True)

    def sample(self, time_s: float, value: float, rate: float, error: float, command: float) -> None:
        self._append({"s": [time_s, value, rate, error, command]})

    def echo(self, time_s: float, pwm_us: int) -> None:
        self._append({"e": [time_s, pwm_us]})

    def update(self, **fields: Any) -> None:
        """Metadata fields that changed (e.g. ``setpoint``, ``relay_start_index``, ``outcome``); flushed at once."""
        self._append({"set": fields})
        self.flush()

    def _append(self, obj: dict[str, Any]) -> None:
        if self._handle is None:
            return
        self._pending.append(json.dumps(obj, separators=(",", ":")) + "\n")
        self.lines += 1
        if self._clock() - self._last_flush >= JOURNAL_FLUSH_S:
            self.flush()

    def flush(self, fsync: bool = False) -> None:
        """Hand the pending lines to the operating system; fsync if asked or if it is time to."""
        if self._handle is None:
            return
        try:
            if self._pending:
                self._handle.write("".join(self._pending))
                self._pending.clear()
            self._handle.flush()
            now = self._clock()
            self._last_flush = now
            if fsync or now - self._last_fsync >= JOURNAL_FSYNC_S:
                os.fsync(self._handle.fileno())
                self._last_fsync = now
        except (OSError, ValueError) as exc:
            log.error("record journal %s could not be written (%s); it stops here", self.path, exc)
            self._abandon()

    def close(self, remove: bool = False) -> None:
        """Flush, fsync and close; ``remove`` deletes the journal (the final record is in place)."""
        if self._handle is not None:
            self.flush(fsync=True)
            self._abandon()
        if remove:
            try:
                self.path.unlink(missing_ok=True)
            except OSError as exc:
                log.warning("could not remove the record journal %s: %s", self.path, exc)

    def _abandon(self) -> None:
        handle, self._handle = self._handle, None
        self._pending.clear()
        if handle is not None:
            with contextlib.suppress(OSError):
                handle.close()


class Recorder:
    """A :class:`RunRecord` being filled by a running experiment, mirrored into its journal.

    Parameters
    ----------
    record : RunRecord
        The record to fill.
    path : Path or None
        Where the final record goes (``*.record.json``; the journal beside it, see :func:`journal_path`).
        None: keep the record in memory only (no journal, nothing saved).
    """

    def __init__(self, record: RunRecord, path: Path | None) -> None:
        self.record = record
        self.path = path
        self._journal = RecordJournal(journal_path(path), record) if path is not None else None

    def sample(self, time_s: float, value: float, rate: float, error: float, command: float) -> None:
        self.record.append(time_s, value, rate, error, command)
        if self._journal is not None:
            self._journal.sample(time_s, value, rate, error, command)

    def echo(self, time_s: float, pwm_us: int) -> None:
        """One override echo (RC_CHANNELS report of the tuned channel) [s of vehicle time, µs]."""
        self.record.echo_time_s.append(time_s)
        self.record.echo_pwm_us.append(pwm_us)
        if self._journal is not None:
            self._journal.echo(time_s, pwm_us)

    def journal(self, *fields: str) -> None:
        """Journal the record's current values of these metadata ``fields`` (one ``set`` line)."""
        if self._journal is not None:
            # dumped, not getattr: nested models (rate_episodes) must reach the journal as plain dicts
            self._journal.update(**self.record.model_dump(mode="python", include=set(fields)))

    def save(self) -> None:
        """Write the final record; then remove the journal, or, if the record could not be written, end the
        journal with the outcome (it is all there is). Never raises on write errors (they are logged)."""
        if self.path is None:
            return
        saved = False
        try:
            self.record.save(self.path)
            saved = True
        except OSError as exc:
            log.error("could not save the run record to %s: %s", self.path, exc)
        if self._journal is not None:
            if not saved:
                self.journal("outcome", "abort_reason", "message", "pilot_watch", "release_confirmed", "notes")
            self._journal.close(remove=saved)
