"""The closed vocabularies that cross module boundaries: model structure, estimator, why things stopped.

Each is a ``StrEnum``, so it compares equal to and serialises as its value (``Structure.AFFINE == "affine"``):
the JSON report and the records keep the strings they always had. Pure: no I/O.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["AbortReason", "DelaySource", "Estimator", "Omega0Limit", "StopReason", "Structure", "Verdict"]


class Structure(StrEnum):
    """Drag structure of the plant model: eq. (1) linear, eq. (2) quadratic ("nonlinear"), eq. (15) both."""

    LINEAR = "linear"
    NONLINEAR = "nonlinear"
    AFFINE = "affine"


class Estimator(StrEnum):
    """Which estimates a design uses: the output-error refinement or the describing function (eqs. 3–6)."""

    REFINED = "refined"
    DF = "df"


class DelaySource(StrEnum):
    """Where a record's transport delay came from."""

    FITTED = "fitted"
    GIVEN = "given"
    ECHO = "echo"
    NONE = "none"


class StopReason(StrEnum):
    """Why a relay experiment ended normally."""

    STEADY = "steady"
    EVIDENCE = "evidence"
    MAX_CYCLES = "max_cycles"
    TIME_LIMIT = "time_limit"


class AbortReason(StrEnum):
    """Why an experiment or a verification step was aborted (``ExperimentAbort.reason``)."""

    EXCURSION = "excursion"
    LINK_LOST = "link_lost"
    MODE_CHANGED = "mode_changed"
    DISARMED = "disarmed"
    TIMEOUT = "timeout"
    INTERRUPTED = "interrupted"
    TELEMETRY_RATE = "telemetry_rate"
    PILOT = "pilot"
    NO_ECHO = "no_echo"
    BAD_SAMPLE = "bad_sample"
    RELEASE_UNCONFIRMED = "release_unconfirmed"


class Omega0Limit(StrEnum):
    """What stopped an automatically chosen ω0 from being faster (selfosc_mav.design.omega0)."""

    SATURATION = "saturation"
    STABILITY = "stability"
    DELAY = "delay"
    RANGE = "range"
    CASCADE = "cascade"
    """Stock ArduSub dialects: among candidates within the limits, the one whose simulated firmware cascade follows
    the model function best (or the fastest within a margin of the best)."""


class Verdict(StrEnum):
    """What a finished tune left on the vehicle (tune-yaw / tune-depth exit codes 0, 3, 4; README "Exit status")."""

    TUNED = "tuned"
    """The new gains are written and read back equal, and passed the verification step when it was asked for."""
    KEPT_SHORT = "kept_short"
    """The new gains missed the NISE threshold but followed the model function better than the previous gains on
    the same step: they were kept."""
    UNCHANGED = "unchanged"
    """Nothing changed on the vehicle: a dry run, a design the stability check rejected, or the previous gains put
    back (``--revert-on-fail``, or they did better on the same step)."""
