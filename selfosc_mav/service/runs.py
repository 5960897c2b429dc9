"""The service's runs: one at a time, in a worker thread, through the same :func:`selfosc_mav.tune.tune` as
the command line.

:meth:`RunManager.start` refuses a second run (:class:`RunConflict`) and a vehicle without a heartbeat
(:class:`VehicleNotReady`), checks the options against the profile, and starts the worker. The worker holds the
link (:meth:`LinkHolder.using`), wraps it in a :class:`~selfosc_mav.service.tap.RunLink` (the Stop, the sample
tap) and calls ``tune`` with a progress callback and the ``on_experiment`` hook; everything it learns goes to
the run's :class:`~selfosc_mav.service.events.EventLog` (``sample``, ``progress``, ``state``, ``log``,
``result``). Nothing a reader of the events does can reach the worker. Each run writes into its own folder
``<out>/<run id>/`` (records, report, plot, tuned file, backup, and ``run.json``, the state the history reads).

States: ``starting`` (waiting for the link, the dialect) → ``running`` (the relay experiments) → ``writing``
(identification, design, parameters) → ``verifying`` (the step of ``verify``) → ``done`` | ``failed`` |
``stopped``.

A run's outcome is the command line's: ``verdict`` is the :class:`~selfosc_mav.enums.Verdict` of
:func:`selfosc_mav.tune.verdict_of` (``tuned``, ``kept_short``, ``unchanged``), ``exit_code`` what
``tune-yaw`` / ``tune-depth`` would have exited with (README "Exit status": 0 tuned, 3 new gains kept, 4 nothing
changed, 1 aborted or failed, 2 bad input, 130 stopped), ``exit`` the same in words. A design the stability check
rejects is a verdict (nothing changed, exit 4), not a failure, as on the command line.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, cast

from pydantic import ValidationError

from selfosc_mav.axes import Axis, spec
from selfosc_mav.cli_common import (
    EXIT_INTERRUPTED,
    EXIT_KEPT,
    EXIT_OK,
    EXIT_UNCHANGED,
    EXIT_USAGE,
    EXIT_VERDICT,
)
from selfosc_mav.config import VehicleProfile
from selfosc_mav.enums import Verdict
from selfosc_mav.errors import ConfigError, ExperimentAbort, SelfOscError, UnstableDesignError
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.files import write_atomic
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.report import human_summary
from selfosc_mav.results import TuneResult, Verification
from selfosc_mav.service.events import EventLog
from selfosc_mav.service.feed import EventLogHandler, RunFeed
from selfosc_mav.service.options import RunOptionsBase
from selfosc_mav.service.status import LinkHolder
from selfosc_mav.service.tap import RunLink, StopRequested
from selfosc_mav.tune import TuneOptions, tune, verdict_of

__all__ = ["RUN_FILE", "TERMINAL", "VERDICT_EXIT", "VERDICT_WORDS", "Run", "RunConflict", "RunManager",
           "VehicleNotReady", "load_report", "read_report", "report_verdict", "run_summary"]

log = logging.getLogger(__name__)

#: The run's own record in its folder: id, axis, state, times, outcome, options.
RUN_FILE = "run.json"
TERMINAL = frozenset({"done", "failed", "stopped"})

TuneFunction = Callable[..., Any]

#: The exit code of each verdict (as cli_tune's: README "Exit status").
VERDICT_EXIT = {Verdict.TUNED: EXIT_OK, Verdict.KEPT_SHORT: EXIT_KEPT, Verdict.UNCHANGED: EXIT_UNCHANGED}
#: Each verdict in the words of README "Exit status".
VERDICT_WORDS = {Verdict.TUNED: "tuned", Verdict.KEPT_SHORT: "new gains kept",
                 Verdict.UNCHANGED: "nothing changed"}


class RunConflict(SelfOscError):
    """A run is going: a second one (or a restore) is refused (HTTP 409)."""


class VehicleNotReady(SelfOscError):
    """No vehicle heartbeat: nothing can be started (HTTP 503)."""


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


@dataclass
class Run:
    """One run of this service process (its folder and events; the history reads finished ones from disk)."""

    id: str
    axis: Axis
    folder: Path
    options: RunOptionsBase
    state: str = "starting"
    started_utc: str = field(default_factory=_now)
    finished_utc: str | None = None
    exit: str | None = None
    """The outcome in words: a verdict's (VERDICT_WORDS), or "stopped", "aborted: REASON", "error"."""
    verdict: Verdict | None = None
    """What the tune left on the vehicle; None when it did not end with a report of its own (stopped, failed)."""
    exit_code: int | None = None
    """What ``tune-yaw`` / ``tune-depth`` would have exited with (module docstring)."""
    summary: str | None = None
    error: str | None = None
    notes: list[str] = field(default_factory=list)
    report: dict[str, Any] | None = None
    events: EventLog = field(default_factory=EventLog)
    link: RunLink | None = None
    stop_requested: str | None = None
    """Who asked the run to stop ("the web page", "the service shutting down"); None: nobody."""

    @property
    def api_axis(self) -> str:
        """The axis as the API names it ("yaw", "depth")."""
        return spec(self.axis).cli_name

    def brief(self) -> dict[str, Any]:
        """The ``run`` of ``GET /api/status`` and one row of ``GET /api/runs``."""
        return {"id": self.id, "axis": self.api_axis, "state": self.state, "started_utc": self.started_utc,
                "finished_utc": self.finished_utc, "exit": self.exit,
                "verdict": None if self.verdict is None else self.verdict.value, "exit_code": self.exit_code,
                "summary": self.summary}

    def record(self) -> dict[str, Any]:
        """What ``run.json`` holds."""
        return {**self.brief(), "error": self.error, "notes": self.notes,
                "options": self.options.model_dump(mode="json")}


def report_verdict(report: Mapping[str, Any]) -> Verdict | None:
    """The verdict of a saved JSON report: :func:`selfosc_mav.tune.verdict_of` of the report's ``written`` and
    ``verification`` read back (the two fields the rule reads: a whole report does not read back as a
    ``TuneResult``, whose dump leaves out what its fits started from); None when they do not read back (another
    format, a damaged file: logged)."""
    try:
        raw = report.get("verification")
        verification = None if raw is None else Verification.model_validate(raw)
        written = report["written"]
        if not isinstance(written, bool):
            raise TypeError(f"written is {written!r}")
    except (KeyError, TypeError, ValidationError) as exc:
        log.warning("report of %s gives no verdict: %s", report.get("axis"), exc)
        return None
    fields: dict[str, Any] = {"written": written, "verification": verification}  # only what verdict_of reads
    result = TuneResult.model_construct(**fields)
    return verdict_of(result, dry_run=False)  # a dry run writes nothing: "not written" decides it alone


def run_summary(report: Mapping[str, Any], verdict: Verdict | None = None) -> tuple[str, str]:
    """The outcome of a finished tune in words and one line, from its JSON report and its verdict (default: the
    report's, :func:`report_verdict`): (exit words, summary). The words are the verdict's (VERDICT_WORDS); a
    dry run says so ("nothing changed (dry run)"), a kept or put-back result the NISE."""
    verdict = report_verdict(report) if verdict is None else verdict
    params = report.get("params_written") or report.get("params_planned") or {}
    gains = ", ".join(f"{k} {v:.4g}" for k, v in params.items())
    stable = ((report.get("design") or {}).get("stability") or {}).get("stable")
    verification = report.get("verification") or None
    exit_ = VERDICT_WORDS[verdict] if verdict is not None else "report unreadable"
    notes = [str(n) for n in report.get("notes") or []]
    if verdict == Verdict.UNCHANGED:
        if any(n.startswith("dry run") for n in notes):
            exit_ += " (dry run)"
        elif not stable:
            exit_ += " (design rejected)"
        elif verification is not None and not verification.get("passed"):
            exit_ += " (previous gains put back)"
    line = f"{report.get('model')} model, design {'stable' if stable else 'UNSTABLE'}; {exit_}: {gains}"
    if verification is not None and verification.get("nise") is not None:
        line += f"; verification NISE {verification['nise']:.1%}"
    return exit_, line


class RunManager:
    """Starts, watches and stops the runs (one at a time) on the held link."""

    def __init__(self, holder: LinkHolder, out_dir: Path, profile: VehicleProfile,
                 tune_fn: TuneFunction = tune) -> None:
        self.holder = holder
        self.out_dir = out_dir
        self.profile = profile
        self._tune = tune_fn
        self._lock = threading.Lock()
        self._current: Run | None = None
        self._runs: dict[str, Run] = {}
        self._thread: threading.Thread | None = None

    @property
    def current(self) -> Run | None:
        """The run going now (None when idle, also while an ended run's last events go out)."""
        with self._lock:
            run = self._current
            return run if run is not None and run.state not in TERMINAL else None

    def get(self, run_id: str) -> Run | None:
        """A run of this process by id."""
        with self._lock:
            return self._runs.get(run_id)

    def start(self, axis: Axis, options: RunOptionsBase) -> Run:
        """Start a run; RunConflict if one is going, VehicleNotReady without a heartbeat, ConfigError for
        options the profile cannot take (the verification step's envelope)."""
        tune_options = options.tune_options(axis, self.out_dir, self.profile)  # ConfigError before anything else
        with self._lock:
            if self._current is not None and self._current.state not in TERMINAL:  # ended: only announcing it
                raise RunConflict(f"run {self._current.id} ({self._current.api_axis}) is {self._current.state}; "
                                  "wait for it to end or stop it")
            if self.holder.user == "restore":
                raise RunConflict("a restore is writing parameters: start the run after it ends")
            if self.holder.link is None:
                raise VehicleNotReady(f"vehicle not ready: no heartbeat on {self.holder.url} "
                                      f"({self.holder.last_error or 'not connected yet'})")
            run = self._new_run(axis, options)
            self._current = run
            self._runs[run.id] = run
        tune_options = dataclasses.replace(tune_options, out_dir=run.folder)
        self._save(run)
        run.events.publish("state", {"state": run.state})
        self._thread = threading.Thread(target=self._work, args=(run, tune_options), name=f"selfosc-run {run.id}",
                                        daemon=True)
        self._thread.start()
        return run

    def stop(self, by: str = "the web page") -> bool:
        """Ask the current run to stop at its next sample (the Ctrl-C path); False when no run is going."""
        with self._lock:
            run = self._current
            if run is None or run.state in TERMINAL:
                return False
            run.stop_requested = by
            if run.link is not None:
                run.link.request_stop()
        run.events.publish("log", {"level": "WARNING", "message": f"stop requested by {by}"})
        log.warning("run %s: stop requested by %s", run.id, by)
        return True

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the current run and wait for its worker (the service is shutting down)."""
        self.stop(by="the service shutting down")
        thread = self._thread
        if thread is not None:
            thread.join(timeout=timeout_s)

    # -- the worker ------------------------------------------------------------------------------------------

    def _new_run(self, axis: Axis, options: RunOptionsBase) -> Run:
        base = f"{spec(axis).cli_name}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
        run_id, n = base, 0
        while (self.out_dir / run_id).exists() or run_id in self._runs:
            n += 1
            run_id = f"{base}-{n}"
        folder = self.out_dir / run_id
        folder.mkdir(parents=True)
        return Run(id=run_id, axis=axis, folder=folder, options=options)

    def _work(self, run: Run, options: TuneOptions) -> None:
        feed = RunFeed(run, options, self.profile, self._set_state, self.holder.note_sample)
        handler = EventLogHandler(run.events, threading.get_ident())
        logging.getLogger("selfosc_mav").addHandler(handler)
        try:
            with self.holder.using("run") as link:
                tap = RunLink(link, feed.on_sample, feed.on_override)
                with self._lock:
                    run.link = tap
                    stop_early = run.stop_requested
                if stop_early:
                    raise StopRequested("stopped from the web page before it began")
                outcome = self._tune(cast(VehicleLink, tap), self.profile, options, progress=feed.on_progress,
                                     on_experiment=feed.on_experiment)
            if run.stop_requested is not None:  # asked while no sample was read (the parameter writes)
                run.notes.append(f"the stop asked by {run.stop_requested} came when no sample was read any more "
                                 "(the parameter writes): the run ended as it would have")
            run.verdict = outcome.verdict
            self._finish(run, "done", text=human_summary(outcome.report))
        except UnstableDesignError as exc:  # a verdict, not a failure (cli_tune: exit 4): nothing was written
            run.verdict = Verdict.UNCHANGED
            self._finish(run, "done", text=f"design rejected: {exc}")
        except KeyboardInterrupt:  # StopRequested: the Ctrl-C path released the override, wrote nothing more
            by = run.stop_requested or "an interrupt"
            run.notes.append(f"stopped by {by}: {_release_outcome(run.folder)}, nothing more written")
            self._finish(run, "stopped", exit_="stopped", code=EXIT_INTERRUPTED)
        except ExperimentAbort as abort:
            stopped = run.stop_requested is not None and abort.reason == "interrupted"
            released = ("RC override released" if abort.release_confirmed is not False else
                        "RC override release NOT confirmed by the vehicle: check it now (send neutral or disarm)")
            self._finish(run, "stopped" if stopped else "failed", exit_=f"aborted: {abort.reason}",
                         error=f"experiment aborted ({abort.reason}): {abort}; {released}, no parameter written",
                         code=EXIT_INTERRUPTED if stopped else EXIT_VERDICT)
        except (SelfOscError, OSError, TimeoutError) as exc:
            self._finish(run, "failed", exit_="error", error=str(exc),
                         code=EXIT_USAGE if isinstance(exc, ConfigError) else EXIT_VERDICT)
        except Exception as exc:  # a bug must still end the run visibly
            log.exception("run %s failed", run.id)
            self._finish(run, "failed", exit_="error", error=f"internal error: {exc!r}")
        finally:
            logging.getLogger("selfosc_mav").removeHandler(handler)

    def _finish(self, run: Run, state: str, *, exit_: str | None = None, error: str | None = None,
                text: str | None = None, code: int | None = None) -> None:
        """End ``run``: ``exit_``/``code`` are the words and exit code of an end without a verdict (stopped,
        aborted, failed); a run with ``run.verdict`` set takes its words and code from the verdict."""
        report = load_report(run.folder)
        run.report = report
        run.error = error
        if report is not None:
            words, line = run_summary(report, run.verdict)
            run.summary = line
            run.notes = [*(report.get("notes") or []), *run.notes]
        else:
            words, run.summary = None, error
        if run.verdict is not None:
            run.exit, run.exit_code = words, VERDICT_EXIT[run.verdict]
        else:
            run.exit, run.exit_code = exit_ or words, code
        run.finished_utc = _now()
        changed = run.state != state
        run.state = state
        self._save(run)  # on disk before anyone hears of the end (the page then asks for the run)
        if changed:
            run.events.publish("state", {"state": state})
        run.events.publish("result", {"state": state, "report": run.report, "summary": text, "error": error,
                                      "exit": run.exit, "verdict": run.brief()["verdict"],
                                      "exit_code": run.exit_code, "notes": run.notes})
        run.events.close()
        with self._lock:
            if self._current is run:
                self._current = None
        log.info("run %s %s%s", run.id, state, f": {error}" if error else "")

    def _set_state(self, run: Run, state: str) -> None:
        if run.state != state:
            run.state = state
            run.events.publish("state", {"state": state})

    def _save(self, run: Run) -> None:
        try:
            write_atomic(run.folder / RUN_FILE, json.dumps(run.record(), indent=2))
        except OSError as exc:
            log.error("cannot save %s: %s", run.folder / RUN_FILE, exc)


def read_report(path: Path) -> dict[str, Any] | None:
    """A JSON report as saved (``TuneResult.model_dump``), or a ``run.json``: the object in a JSON file (None
    when it cannot be read, logged)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        log.warning("%s unreadable: %s", path, exc)
        return None
    return data if isinstance(data, dict) else None


def load_report(folder: Path) -> dict[str, Any] | None:
    """The report tune saved in a run's folder (the newest, should there be several), None if it saved none."""
    paths = sorted(folder.glob("*.report.json"), key=lambda p: p.stat().st_mtime)
    for path in reversed(paths):
        report = read_report(path)
        if report is not None:
            return report
    return None


def _release_outcome(folder: Path) -> str:
    """What the newest record of a run says of the override's release, in words."""
    paths = sorted([*folder.glob("*.record.json"), *folder.glob("*.record.jsonl")], key=lambda p: p.stat().st_mtime)
    if not paths:
        return "no RC override was held"
    try:
        confirmed = RunRecord.load(paths[-1]).release_confirmed
    except ConfigError as exc:
        log.warning("%s", exc)
        confirmed = None
    if confirmed is False:
        return "RC override release NOT confirmed by the vehicle: check it now (send neutral or disarm)"
    return "RC override released" + (" (confirmed by the vehicle)" if confirmed else "")
