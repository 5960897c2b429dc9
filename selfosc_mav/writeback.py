"""Writing parameters to a vehicle without ever leaving it half-written.

A backup of every parameter to be touched goes to a new file first (never overwritten); each write is verified
by its PARAM_VALUE echo; a failure puts back everything already attempted; ``restore_backup`` is the way back.

"No answer" is never taken for "no such parameter": a read that times out is retried until its deadline and
then reported as no answer (:class:`~selfosc_mav.errors.ParameterTimeoutError`); a restore retries every
parameter not yet confirmed until its deadline, and when some cannot be confirmed it says exactly which
(:class:`RestoreIncompleteError`) and how to put them back (``selfosc-mav restore <backup>``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from pathlib import Path

from selfosc_mav.errors import LinkError, ParameterError, ParameterMissingError, ParameterTimeoutError
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.link.params import values_match

log = logging.getLogger(__name__)

#: How long a read (backup, read-back) keeps asking for one parameter before "no answer" [s].
READ_DEADLINE_S = 10.0
#: How long a restore keeps re-sending the parameters not yet confirmed [s].
RESTORE_DEADLINE_S = 30.0
#: A restore stops re-sending a parameter the vehicle answered this many times with another value.
_RESTORE_REFUSALS = 2
#: Wait of one PARAM_SET attempt for its echo inside a restore [s].
_RESTORE_ATTEMPT_S = 2.0
#: Wait of one PARAM_REQUEST_READ attempt [s] (the link re-sends inside it).
_READ_ATTEMPT_S = 3.0


class RestoreIncompleteError(ParameterError):
    """Putting back a backup could not be confirmed for some parameters within the deadline.

    Attributes
    ----------
    unknown : dict[str, float]
        Parameters whose value on the vehicle is unknown, with the backup value each should have.
    restored : list[str]
        Parameters confirmed back at their backup value.
    """

    def __init__(self, message: str, unknown: Mapping[str, float], restored: list[str]) -> None:
        super().__init__(message)
        self.unknown = dict(unknown)
        self.restored = list(restored)


def read_values(link: VehicleLink, names: list[str], deadline_s: float = READ_DEADLINE_S,
                what: str = "read") -> dict[str, float]:
    """Read ``names``, each retried until ``deadline_s`` [s] from its first request.

    Raises
    ------
    ParameterMissingError
        The vehicle said it has no such parameter.
    ParameterTimeoutError
        No answer within the deadline (the message says "no answer", never "no such parameter").
    """
    values: dict[str, float] = {}
    for name in names:
        deadline = time.monotonic() + deadline_s
        attempts = 0
        while True:
            attempts += 1
            started = time.monotonic()
            try:
                values[name] = link.read_param(name, timeout_s=max(0.5, min(_READ_ATTEMPT_S,
                                                                             deadline - time.monotonic())))
                break
            except ParameterMissingError:
                raise
            except (ParameterError, LinkError) as exc:
                # On a link without PARAM_ERROR a timeout reads like "no parameter": after an echoed write or
                # within a known dialect that is a lost answer, so keep asking until the deadline.
                if time.monotonic() >= deadline:
                    raise ParameterTimeoutError(
                        f"{what} of {name}: no answer from the vehicle after {attempts} attempt(s) in "
                        f"{deadline_s:g} s ({type(exc).__name__})"
                    ) from exc
                log.info("%s of %s: no answer yet (attempt %d), asking again", what, name, attempts)
                if time.monotonic() - started < 0.2:  # a link that fails at once (dead): do not spin
                    time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    return values


def write_verified(link: VehicleLink, params: Mapping[str, float], backup: Mapping[str, float],
                   restore_deadline_s: float = RESTORE_DEADLINE_S, backup_path: Path | None = None) -> dict[str, float]:
    """Write each parameter with read-back verification; on any failure put back what was changed.

    The parameter whose write failed is put back too: a PARAM_SET whose echo was lost may still have been
    applied. Returns the values the vehicle stored. Raises ParameterError (after the rollback) naming the
    parameter — a :class:`RestoreIncompleteError` when the rollback itself could not be confirmed; an
    interruption (Ctrl-C, SIGTERM) rolls back the same way and is re-raised.
    """
    written: dict[str, float] = {}
    attempted: list[str] = []
    try:
        for name, value in params.items():
            attempted.append(name)
            written[name] = link.write_param(name, value)
    except BaseException as exc:
        to_restore = {name: backup[name] for name in attempted}
        try:
            restore_backup(link, to_restore, deadline_s=restore_deadline_s, backup_path=backup_path)
        except RestoreIncompleteError as again:
            if isinstance(exc, ParameterError | LinkError):
                raise RestoreIncompleteError(f"{_describe_failure(exc)}; {again}", again.unknown,
                                             again.restored) from exc
            log.error("interrupted while writing parameters: %s", again)
            raise exc from None
        detail = f"restored {', '.join(attempted)} from the backup"
        if isinstance(exc, ParameterError | LinkError):
            raise ParameterError(f"{_describe_failure(exc)}; {detail}") from exc
        log.error("interrupted while writing parameters: %s", detail)
        raise
    return written


def _describe_failure(exc: BaseException) -> str:
    if isinstance(exc, ParameterTimeoutError):
        return f"no answer from the vehicle: {exc}"
    return str(exc)


def read_back(link: VehicleLink, params: Mapping[str, float],
              deadline_s: float = READ_DEADLINE_S) -> tuple[dict[str, float], bool]:
    """Read every parameter again (retried, see :func:`read_values`) and compare within float32 precision.

    Raises ParameterTimeoutError when a parameter gives no answer within ``deadline_s``.
    """
    values = read_values(link, list(params), deadline_s=deadline_s, what="read-back")
    same = all(values_match(v, values[n]) for n, v in params.items())
    return values, same


def restore_backup(link: VehicleLink, backup: Mapping[str, float], deadline_s: float = RESTORE_DEADLINE_S,
                   backup_path: Path | None = None) -> dict[str, float]:
    """Write a backup's values back, each verified by its echo; retried until ``deadline_s`` [s].

    Every parameter not yet confirmed is sent again, round after round, until all are confirmed or the
    deadline passes; one the vehicle answered twice with another value (it clamps or refuses it) is not sent
    again: that is an answer, not a lost datagram. Returns the values the vehicle stored.

    Raises
    ------
    RestoreIncompleteError
        Some parameters could not be confirmed: the message names them (their value on the vehicle is
        unknown) and how to put them back (``selfosc-mav restore <backup>``).
    """
    stored: dict[str, float] = {}
    pending = dict(backup)
    refused: dict[str, float] = {}  # the vehicle answered with another value, twice: resending will not help
    answers: dict[str, int] = {}
    problems: dict[str, str] = {}
    deadline = time.monotonic() + deadline_s
    rounds = 0
    try:
        while pending:
            rounds += 1
            for name, value in list(pending.items()):
                remaining = deadline - time.monotonic()
                if remaining <= 0 and rounds > 1:
                    break
                try:
                    stored[name] = link.write_param(name, value, retries=0,
                                                    timeout_s=max(0.2, min(_RESTORE_ATTEMPT_S, remaining)))
                    del pending[name]
                    problems.pop(name, None)
                except (ParameterError, LinkError) as exc:
                    problems[name] = str(exc)
                    if isinstance(exc, ParameterError) and not isinstance(exc, ParameterTimeoutError):
                        answers[name] = answers.get(name, 0) + 1  # an answer, not a loss (the 2nd: no race)
                        if answers[name] >= _RESTORE_REFUSALS:
                            refused[name] = pending.pop(name)
            if not pending or time.monotonic() >= deadline:
                break
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    except BaseException:
        if pending or refused:
            log.error("restore interrupted: %s", _unknown_text({**pending, **refused}, backup_path))
        raise
    unconfirmed = {**pending, **refused}
    if unconfirmed:
        detail = "; ".join(f"{n}: {problems.get(n, 'not attempted')}" for n in unconfirmed)
        done = f"restored {', '.join(stored)} from the backup; " if stored else ""
        raise RestoreIncompleteError(
            f"{done}could not confirm the restore of the rest within {deadline_s:g} s ({rounds} round(s)): "
            f"{_unknown_text(unconfirmed, backup_path)} (last errors: {detail})",
            unconfirmed, list(stored),
        )
    if rounds > 1:
        log.info("restore confirmed after %d rounds", rounds)
    return stored


def _unknown_text(pending: Mapping[str, float], backup_path: Path | None) -> str:
    names = ", ".join(f"{n} (should be {v:.9g})" for n, v in pending.items())
    where = str(backup_path) if backup_path is not None else "<backup>"
    return (f"the values of {names} on the vehicle are UNKNOWN; put them back with: "
            f"selfosc-mav restore {where}")
