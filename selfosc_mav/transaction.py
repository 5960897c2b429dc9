"""The gain-writing transaction: backup → write → read back → verify → keep the better or revert.

Nothing is written unless a backup of every parameter to be touched is on disk; each write is verified by its
echo and all are read back, compared by the one float32 rule (:func:`selfosc_mav.link.params.values_match`,
also used for the restore); any failure puts the backup back before it is raised. With ``--verify`` the
guarded closed-loop step decides: a pass keeps the new gains; a miss with ``--revert-on-fail`` restores the
backup; a miss without it gives the previous gains the same step and keeps whichever set followed the model
function better. The vehicle is never left worse than it was found.

Also here: which parameter dialect to write (:func:`resolve_dialect`) and the atomic tuned-parameter file.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from selfosc_mav.axes import Axis, spec
from selfosc_mav.backup import backup_parameters, read_backup
from selfosc_mav.config import Dialect
from selfosc_mav.design.ardusub_cascade import FirmwareSettings
from selfosc_mav.design.ardusub_cascade_loops import inv_sqrt_controller
from selfosc_mav.design.dialects import (
    ARDUSUB_DIALECTS,
    DIALECT_PROBES,
    compensation_parameter_names,
    without_compensation,
)
from selfosc_mav.design.model_function import ModelFunction
from selfosc_mav.enums import AbortReason
from selfosc_mav.errors import (
    ConfigError,
    LinkError,
    ParameterError,
    ParameterMissingError,
    ParameterTimeoutError,
)
from selfosc_mav.files import write_atomic
from selfosc_mav.link.base import VehicleLink
from selfosc_mav.link.params import param_presence, values_match
from selfosc_mav.paramfile import format_params
from selfosc_mav.results import Verification, WriteOutcome
from selfosc_mav.verify import StepGuard, VerificationAbort, verify_step_response
from selfosc_mav.writeback import (
    READ_DEADLINE_S,
    RESTORE_DEADLINE_S,
    RestoreIncompleteError,
    read_back,
    restore_backup,
    write_verified,
)

log = logging.getLogger(__name__)

DIALECTS = ("ipd", "ardusub-4.6", "ardusub-4.7")
#: How long ``--dialect auto`` may take to decide whether the vehicle has one probe parameter [s]; proving a
#: name absent on ArduSub <= 4.6 (which ignores unknown names) takes the complete parameter list.
DIALECT_TIMEOUT_S = 30.0
#: After a link loss in the verification step, how long to wait for the heartbeat to come back before the
#: backup is restored anyway [s]; if it does not, writes cannot succeed and the new gains stay.
LINK_BACK_GRACE_S = 3.0

#: Default verification window: 12/ω0 [s] (the model function has settled), but never shorter than this [s]:
#: the creep and hunting the thrusters' dead band causes on the firmware take longer than the model does.
#: Firmware traces (README "Stock cascade in ALT_HOLD", "Tuned sets"): the stock heading creeps past its
#: target to a peak at 7 s and is not within 5 % at 15 s; the tuned ω0 2 yaw still hunts at 15 s (final
#: 0.92–0.94), while the 6 s window of 12/ω0 reported NISE 2.8 % against 4.9–9.2 % over the 15 s recording.
MIN_WINDOW_S = 15.0
WINDOW_PER_OMEGA0 = 12.0
#: A depth step is kept within this share of the firmware's position-error clamp (:func:`position_error_clamp_m`):
#: at the clamp the target is moved, so the step would be cut short; the margin keeps it a plain step.
CLAMP_SHARE = 0.9
#: A step this close above the share still fits [m]: the firmware's defaults give 0.9 · 1.111 = 1.000 m for the
#: default 1 m step (PSC_POSZ_P 3, PILOT_SPEED_UP and PILOT_ACCEL_Z 200).
CLAMP_TOLERANCE_M = 0.001
#: The ArduSub Z position P gain per dialect's name; the pilot limits are cm/s and cm/s² on 4.6 and 4.7 alike
#: (firmware traces params/ardusub-4.7.0-dev-…-defaults.parm: PILOT_SPEED_UP 200, PILOT_ACCEL_Z 200).
POS_P_NAMES = ("PSC_D_POS_P", "PSC_POSZ_P")
PILOT_LIMITS = ("PILOT_SPEED_UP", "PILOT_SPEED_DN", "PILOT_ACCEL_Z")
#: How long the clamp's parameters may take to read [s] (they only shape the step; unread, it is kept).
CLAMP_READ_S = 5.0


def verification_window_s(omega0_rad_s: float) -> float:
    """The default verification window [s]: max(12/ω0, :data:`MIN_WINDOW_S`) (``--verify-duration`` overrides)."""
    return max(WINDOW_PER_OMEGA0 / omega0_rad_s, MIN_WINDOW_S)


def position_error_clamp_m(pos_p: float, speed_m_s: float, accel_m_s2: float) -> float:
    """The largest Z position error [m] AC_PosControl lets its P stage see: a target further from the vehicle is
    moved to that distance (AC_P_1D ``update_all``; limits from ``set_limits`` = inv_sqrt_controller of the
    pilot speed [m/s] with the pilot acceleration [m/s²]: ArduSub's ALT_HOLD init sets the U correction
    speed and acceleration from −get_pilot_speed_dn(), PILOT_SPEED_UP and PILOT_ACCEL_Z).
    1.11 m at the defaults (P 3, 2 m/s, 2 m/s²), as the firmware's ±2 m steps showed (traces README)."""
    return float(inv_sqrt_controller(speed_m_s, pos_p, accel_m_s2))


def resolve_dialect(link: VehicleLink, requested: Dialect, probe_timeout_s: float = DIALECT_TIMEOUT_S) -> str:
    """The parameter dialect to write: ``requested`` unless ``auto``.

    ``auto`` asks the vehicle whether it has one parameter per dialect (:data:`DIALECT_PROBES`), in order:
    IPD_* present → ``ipd`` (the simulator's native I-PD); PSC_D_POS_P → ``ardusub-4.7`` (master names,
    metre units); PSC_POSZ_P → ``ardusub-4.6`` (cm units). A stock ArduSub has no IPD_* parameters. Each
    answer is retried within ``probe_timeout_s`` [s] (``param_presence``), so a lost datagram cannot change
    the dialect.

    Raises
    ------
    ParameterTimeoutError
        A probe could not be decided (no answer): exit 1, never taken for an absent parameter.
    ConfigError
        The vehicle definitely has none of the probes: pass ``--dialect``.
    """
    if requested != "auto":
        if requested not in DIALECTS:
            raise ConfigError(f"unknown dialect {requested!r}; use auto or one of {', '.join(DIALECTS)}")
        return requested
    names = [name for name, _ in DIALECT_PROBES]
    present: dict[str, bool] = {}
    # the first probe alone (the simulator answers it at once), then the others together: one read window and at
    # most one more parameter list between them, on a firmware that is silent about unknown names
    for group in (names[:1], names[1:]):
        try:
            present.update(param_presence(link, group, probe_timeout_s))
        except ParameterTimeoutError as exc:
            raise ParameterTimeoutError(
                f"cannot tell the parameter dialect: no answer from the vehicle about {', '.join(group)} ({exc}); "
                "nothing was done. Check the link, or pass --dialect"
            ) from exc
        for name, dialect in DIALECT_PROBES:
            if present.get(name):
                log.info("dialect %s (the vehicle has %s)", dialect, name)
                return dialect
            if name not in present:
                break  # an earlier probe is undecided yet: a later one cannot win
    raise ConfigError(
        "the vehicle has none of " + ", ".join(n for n, _ in DIALECT_PROBES) + ": cannot tell which gains to "
        "write; pass --dialect, or run with --dry-run to get the design"
    )


#: How long the read of an earlier tune's thruster-map parameters may take [s] (only a vehicle without them, which
#: ignores unknown names, lets it run out; then nothing is reset).
COMPENSATION_READ_S = 2.0


def drop_absent_compensation(link: VehicleLink, axis: Axis, planned: dict[str, float],
                              probe_timeout_s: float = DIALECT_TIMEOUT_S) -> tuple[dict[str, float], str | None]:
    """The ``ipd`` dialect's thruster-map parameters (IPD_<AXIS>_TDZ/_TEXP/_TREV) made consistent with the vehicle,
    asked before the backup (which would refuse a missing name); returns the parameters to write and a note.

    * Planned, but the vehicle lacks them (an older simulator or firmware): dropped, and the note says so.
    * Not planned (a design without a thruster map, in command units) on an ``ipd`` vehicle whose values are not
      the identity (an earlier tune's compensation): the identity (0, 1, 1) is added, so these gains are not sent
      through a stale map.
    * Otherwise unchanged, no note.

    Raises
    ------
    ParameterTimeoutError
        The vehicle did not answer whether it has the first one: nothing was done.
    """
    names = compensation_parameter_names(axis)
    planned_names = [n for n in names if n in planned]
    if planned_names:
        if param_presence(link, planned_names[:1], probe_timeout_s)[planned_names[0]]:
            return planned, None
        return without_compensation(axis, planned)
    if not any(n.startswith(spec(axis).ipd_prefix) for n in planned):
        return planned, None  # an ArduSub dialect: no thruster-map parameters at all
    now = link.read_params(names, timeout_s=min(COMPENSATION_READ_S, probe_timeout_s)).values
    identity = dict(zip(names, (0.0, 1.0, 1.0), strict=True))
    if len(now) < len(names) or all(values_match(identity[n], now[n]) for n in names):
        return planned, None
    stale = ", ".join(f"{n}={now[n]:g}" for n in names)
    return {**planned, **identity}, (f"the vehicle's thruster-map compensation from an earlier tune ({stale}) is set "
                                     "back to linear: this design has no thruster map (its gains are in command units)")


#: How long the read of the firmware settings the cascade simulation needs may take [s] (a firmware without one of
#: them, which ignores unknown names, lets it run out; the recorded firmware's default is then used).
SETTINGS_READ_S = 3.0


def read_firmware_settings(link: VehicleLink, dialect: str, loop_delay_s: float = 0.0,
                           timeout_s: float = SETTINGS_READ_S) -> tuple[FirmwareSettings, str | None]:
    """The vehicle's own values of the cascade parameters the mapping does not write (PSC_ACCZ_FF, the filters, the
    pilot limits, ...: :meth:`FirmwareSettings.parameter_names` of the dialect's era), read before the design so
    the cascade simulation runs the vehicle's firmware, not the recorded defaults; and a note naming what was not
    answered or differs from those defaults (None: nothing to say). ``ipd``: the defaults, no read."""
    era = ARDUSUB_DIALECTS.get(dialect)
    if era is None:
        return FirmwareSettings(loop_delay_s=max(loop_delay_s, 0.0)), None
    reads = link.read_params(FirmwareSettings.parameter_names(era), timeout_s=timeout_s)
    settings = FirmwareSettings.from_params(reads.values, loop_delay_s)
    parts = []
    differ = settings.differing()
    if differ:
        parts.append("the cascade simulation uses the vehicle's " + ", ".join(
            f"{name} {mine:g} (default {theirs:g})" for name, (mine, theirs) in differ.items()))  # fmt: skip
    missing = [*reads.unanswered, *reads.errors]
    if missing:
        parts.append(f"{', '.join(missing)} not read from the vehicle: the recorded firmware's defaults are used")
    return settings, "; ".join(parts) or None


@dataclass(frozen=True)
class StepPlan:
    """The verification step of ``--verify`` (SI units: heading [rad] or depth [m])."""

    axis: Axis
    model_function: ModelFunction
    step: float
    duration_s: float
    nise_threshold: float
    guard: StepGuard
    revert_on_fail: bool = False
    explicit_duration: bool | None = None
    """``duration_s`` is the user's ``--verify-duration`` (kept as is); None: taken as the user's unless it is
    12/ω0, the value the tune pipeline passes without the option, which :func:`verification_window_s` replaces."""
    explicit_step: bool | None = None
    """``step`` is the user's ``--verify-step`` (cut to the clamp with a warning); None: the user's unless it is
    the axis's default step."""
    start: Callable[[list[str]], None] | None = None
    """Takes the vehicle to where the step should start (depth: the profile's setpoint, in the vehicle's hold),
    its notes appended to the list; called just before the step, under the step's rollback rules. Between the
    experiments and the step the vehicle was released at neutral while the design and the writes ran: a buoyant
    one has drifted up meanwhile (the SITL vehicle rises 0.1 m/s) and may be out of the envelope."""


class GainTransaction:
    """The parameters of one tune on their way to the vehicle; :attr:`outcome` and :attr:`notes` say how far.

    ``read_deadline_s``: how long the backup read and the read-back keep asking for one parameter [s];
    ``restore_deadline_s``: how long a rollback keeps re-sending the parameters not yet confirmed [s].
    """

    def __init__(self, link: VehicleLink, planned: dict[str, float], *, read_deadline_s: float = READ_DEADLINE_S,
                 restore_deadline_s: float = RESTORE_DEADLINE_S) -> None:
        self.link = link
        self.outcome = WriteOutcome(planned=planned)
        self.verification: Verification | None = None
        self.notes: list[str] = []
        self.read_deadline_s = read_deadline_s
        self.restore_deadline_s = restore_deadline_s
        self._backup: dict[str, float] = {}
        self._backup_path: Path | None = None

    @property
    def planned(self) -> dict[str, float]:
        return self.outcome.planned

    def write_tuned_file(self, path: Path, header: str) -> Path:
        """The design's parameters as a NAME VALUE file, written atomically (a dry run gets one too)."""
        written = write_atomic(path, format_params(self.planned, header=header))
        self.outcome.tuned_params_file = str(written)
        return written

    def back_up(self, out_dir: Path, vehicle: str, axis: Axis, dialect: str) -> Path:
        """Read every parameter to be written and save them to a new backup file (nothing written before)."""
        try:
            path = backup_parameters(self.link, list(self.planned), out_dir, vehicle, axis, dialect,
                                     deadline_s=self.read_deadline_s)
        except ParameterError as exc:
            kind = (ParameterTimeoutError if isinstance(exc, ParameterTimeoutError) else
                    ParameterMissingError if isinstance(exc, ParameterMissingError) else ParameterError)
            raise kind(f"backup before writing failed, nothing was written: {exc}") from exc
        self.outcome.backup = str(path)
        self._backup, self._backup_path = read_backup(path).values, path
        return path

    def _where(self) -> str:
        return str(self._backup_path or "the backup")

    def _roll_back(self, why: str) -> str:
        """Put the backup back (retried until the restore deadline); returns what the parameters are now.

        Raises RestoreIncompleteError (after noting it) when the restore cannot be confirmed.
        """
        try:
            restore_backup(self.link, self._backup, deadline_s=self.restore_deadline_s, backup_path=self._backup_path)
        except RestoreIncompleteError as exc:
            self.notes.append(f"{why}: {exc}")
            raise
        self.outcome.written = False
        state = f"the previous gains were restored from {self._where()}"
        self.notes.append(f"{why}: {state}")
        return state

    def write_and_read_back(self) -> None:
        """Verified writes, then a read-back of all; any failure puts the backup back.

        Raises ParameterError after the rollback (a RestoreIncompleteError when the rollback itself could not
        be confirmed: its message names the parameters in an unknown state and the restore command).
        """
        out = self.outcome
        out.written = False
        out.params_written = write_verified(self.link, self.planned, self._backup,
                                            restore_deadline_s=self.restore_deadline_s, backup_path=self._backup_path)
        out.written = True
        try:
            out.readback, out.verified = read_back(self.link, self.planned, deadline_s=self.read_deadline_s)
        except BaseException as exc:
            out.verified = False
            lost = isinstance(exc, ParameterError | LinkError)
            why = f"read-back got no answer ({exc})" if lost else f"read-back interrupted ({exc!r})"
            try:
                state = self._roll_back(why)
            except RestoreIncompleteError:
                if lost:
                    raise
                raise exc from None
            if lost:
                raise ParameterError(f"{why}; {state}") from exc
            raise
        if not out.verified:
            differ = {n: v for n, v in out.readback.items() if not values_match(self.planned[n], v)}
            why = f"read-back differs from what was written ({differ})"
            raise ParameterError(f"{why}; {self._roll_back(why)}")

    def verify(self, plan: StepPlan) -> None:
        """The guarded verification step on the new gains, and what follows from its outcome.

        Parameter rule after an abort: the new gains are not verified, so the backup is put back — unless the
        abort is a lost link that does not come back within :data:`LINK_BACK_GRACE_S` (writes cannot succeed
        then): the new gains, read back equal, stay, and the message says how to put the previous ones back.
        After a pilot takeover nothing more moves the vehicle (no baseline step, no mode change over the
        pilot's mode). Any other error during the step also restores.
        """

        plan = self.plan_step(plan)

        def run_step(expect_mode: int | None) -> Verification:
            return verify_step_response(self.link, plan.axis, plan.model_function, plan.step, plan.duration_s,
                                        plan.nise_threshold, guard=plan.guard, expect_mode=expect_mode,
                                        notes=self.notes)

        try:
            if plan.start is not None:
                plan.start(self.notes)
            self.verification = verification = run_step(None)
        except KeyboardInterrupt:
            self.notes.append("verification step interrupted")
            if plan.revert_on_fail:
                self._roll_back("interrupted (--revert-on-fail)")
            raise
        except VerificationAbort as abort:
            self.notes.append(str(abort))
            raise self._after_abort(abort) from abort
        except Exception as exc:
            self.notes.append(f"verification step did not complete: {exc!r}")
            self._roll_back("the new gains are not verified")
            raise
        if verification.passed:
            return
        if plan.revert_on_fail:
            self._roll_back(f"verification failed (NISE {verification.nise:.1%})")
            verification.reverted = True
            return
        try:
            mode_left = self.link.status().custom_mode
        except LinkError as exc:
            raise VerificationAbort(AbortReason.LINK_LOST, f"link lost after the verification step ({exc})",
                                    moved=True, parameters="the new gains stay") from exc
        self._keep_the_better_gains(verification, lambda: run_step(mode_left))

    def plan_step(self, plan: StepPlan) -> StepPlan:
        """The step as it will be made: the default window (:func:`verification_window_s`), and a depth step on
        an ArduSub dialect kept within :data:`CLAMP_SHARE` of the position-error clamp (a note says so)."""
        mf = plan.model_function
        explicit = plan.explicit_duration
        if explicit is None:
            explicit = not math.isclose(plan.duration_s, WINDOW_PER_OMEGA0 / mf.omega0_rad_s, rel_tol=1e-9)
        duration = plan.duration_s if explicit else verification_window_s(mf.omega0_rad_s)
        step = plan.step
        if not spec(plan.axis).wrapped:
            explicit_step = plan.explicit_step
            if explicit_step is None:
                explicit_step = not math.isclose(step, spec(plan.axis).default_verify_step_si, rel_tol=1e-9)
            step = self._step_within_clamp(step, explicit_step, with_previous=not plan.revert_on_fail)
        return replace(plan, step=step, duration_s=duration)

    def _step_within_clamp(self, step: float, explicit: bool, with_previous: bool = True) -> float:
        """``step`` [m down], or the largest that fits CLAMP_SHARE of the firmware's clamp (ArduSub dialects).

        ``with_previous``: the same step may then be given to the previous gains (the comparison of
        :meth:`_keep_the_better_gains`), so it must fit the clamp of both P gains, the new one read back and the
        previous one from the backup: both runs then see the same, uncut step."""
        p_name = next((name for name in POS_P_NAMES if name in self.planned), None)
        if p_name is None:
            return step  # the I-PD dialect: no ArduSub position controller, no clamp
        reads = self.link.read_params([p_name, *PILOT_LIMITS], timeout_s=min(CLAMP_READ_S, self.read_deadline_s))
        missing = [n for n in (p_name, *PILOT_LIMITS) if n not in reads.values]
        if missing:
            self.notes.append(f"the position-error clamp is not known ({', '.join(missing)} not read): the "
                              f"{step:g} m verification step is kept")
            return step
        values = reads.values
        # the step goes down: AC_PosControl limits a downward error with the down speed (0 = PILOT_SPEED_UP,
        # ArduSub get_pilot_speed_dn)
        speed = (values["PILOT_SPEED_DN"] or values["PILOT_SPEED_UP"]) / 100.0
        accel = values["PILOT_ACCEL_Z"] / 100.0
        gains = {"": values[p_name]}  # read back after the write: the new gains' P
        previous = self._backup.get(p_name)
        if with_previous and previous is not None and previous != values[p_name]:
            gains = {" (new)": values[p_name], " (previous)": previous}
        # the larger P has the smaller clamp: the step that fits it fits both
        which, pos_p = min(gains.items(), key=lambda kv: position_error_clamp_m(kv[1], speed, accel))
        clamp = position_error_clamp_m(pos_p, speed, accel)
        fits = CLAMP_SHARE * clamp
        if clamp <= 0.0 or step <= fits + CLAMP_TOLERANCE_M:
            return step
        both = " (the same step is given to both gain sets)" if len(gains) > 1 else ""
        text = (f"the {step:g} m depth step exceeds {CLAMP_SHARE:.0%} of ArduSub's position-error clamp "
                f"v²/(2a) + a/(2P²) = {clamp:.3f} m (v = {speed:g} m/s, a = {accel:g} m/s², {p_name} = "
                f"{pos_p:g}{which}; AC_PosControl would cut it short): the step is {fits:.3f} m{both}")
        if explicit:
            log.warning("--verify-step: %s", text)
        self.notes.append(text)
        return fits

    def _after_abort(self, abort: VerificationAbort) -> VerificationAbort:
        """What the parameters are after an aborted step (module rule), as the abort to raise."""
        grace = min(LINK_BACK_GRACE_S, self.restore_deadline_s)
        if abort.reason == AbortReason.LINK_LOST and not _link_is_back(self.link, grace):
            abort.parameters = (f"the new gains (read back equal, not verified by the step) stay on the vehicle; put "
                                f"back the previous ones with: selfosc-mav restore {self._backup_path or '<backup>'}")
            self.notes.append(abort.parameters)
        else:
            try:
                abort.parameters = self._roll_back("the new gains are not verified")
            except RestoreIncompleteError as exc:
                abort.parameters = str(exc)
            self.outcome.written = False
        return VerificationAbort(abort.reason, f"{abort}; {abort.parameters}", moved=abort.moved,
                                 parameters=abort.parameters)

    def _keep_the_better_gains(self, new: Verification, step_on_current_gains: Callable[[], Verification]) -> None:
        """The new gains missed the model function: never leave the vehicle worse than it was found.

        The previous gains (the backup) are put back and given the same step; whichever set followed the model
        function better stays. An interrupt, an abort (the pilot took over, the link was lost) or a failed step
        here leaves the previous gains in place; a pilot takeover is never followed by anything more.
        """
        self._roll_back(f"verification failed (NISE {new.nise:.1%})")
        new.reverted = True
        self.notes.append("the same step on the previous gains decides which set stays")
        try:
            baseline = step_on_current_gains()
        except VerificationAbort as abort:
            state = f"the previous gains (restored from {self._where()}) stay"
            self.notes.append(f"the step on the previous gains: {abort}; they stay")
            raise VerificationAbort(abort.reason, f"{abort}; {state}", moved=abort.moved, parameters=state) from abort
        except BaseException as exc:
            self.notes.append(f"the step on the previous gains did not complete ({exc!r}); they stay")
            raise
        new.baseline_nise = baseline.nise
        if baseline.nise <= new.nise:
            self.notes.append(f"the previous gains did better (NISE {baseline.nise:.1%}): they stay")
            return
        self.write_and_read_back()
        new.reverted = False
        self.notes.append(f"the previous gains did worse (NISE {baseline.nise:.1%}): the new gains were written "
                          "again and stay")


def _link_is_back(link: VehicleLink, grace_s: float) -> bool:
    """Whether a fresh vehicle heartbeat is seen within ``grace_s`` [s] (writes can succeed again)."""
    deadline = time.monotonic() + grace_s
    while True:
        try:
            if link.status().heartbeat_age_s < 1.5:
                return True
        except LinkError:
            pass
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)
