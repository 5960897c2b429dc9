"""The one error hierarchy of selfosc_mav.

Every class also subclasses the matching built-in, so callers that only know Python's own
exceptions (``ValueError``, ``TimeoutError`` ...) still catch the right thing.
"""

from __future__ import annotations


class SelfOscError(Exception):
    """Base of every error raised on purpose by selfosc_mav."""


class ConfigError(SelfOscError, ValueError):
    """Bad input: a value, option or file that cannot be used. The message names the value and its source."""


class IdentificationError(SelfOscError, ValueError):
    """A record from which no model can be identified (no oscillation, too few cycles, bad data)."""


class DesignError(SelfOscError, ValueError):
    """A controller design that cannot be made from the given model and model function."""


class UnstableDesignError(DesignError):
    """A design that the stability conditions of the paper (section 3.3) reject."""


class LinkError(SelfOscError, ConnectionError):
    """The MAVLink connection failed or the vehicle stopped answering."""


class LinkTimeoutError(LinkError, TimeoutError):
    """Nothing arrived from the vehicle within the allowed time."""


class CommandRejectedError(LinkError):
    """The vehicle answered a command (arm, mode, message interval) with a refusal."""


class ParameterError(SelfOscError, RuntimeError):
    """A parameter could not be read, or a write could not be verified by reading it back."""


class ParameterTimeoutError(ParameterError, TimeoutError):
    """No answer to a parameter request within its deadline, after every retry.

    The vehicle may well have the parameter (a lost datagram looks the same as a slow vehicle); this is never
    to be read as "no such parameter".
    """


class ParameterMissingError(ParameterError, LookupError):
    """The vehicle has no such parameter: it said so (PARAM_ERROR), or its complete parameter list lacks it."""


class ExperimentAbort(SelfOscError, RuntimeError):
    """A relay experiment stopped before it finished: overrides were released, the record kept, nothing written.

    Attributes
    ----------
    reason : str
        Short machine-readable reason (``"excursion"``, ``"link_lost"``, ``"mode_changed"``, ``"disarmed"``,
        ``"timeout"``, ``"interrupted"``, ``"telemetry_rate"``, ``"pilot"`` (pilot input on the tuned channel),
        ``"no_echo"`` (no RC_CHANNELS to watch for the pilot), ``"bad_sample"``, ``"release_unconfirmed"`` (the
        vehicle never showed the override released: the tune stops there)).
    release_confirmed : bool or None
        Whether the vehicle confirmed the release of the override (None: no override was held, or the link
        cannot tell).
    """

    def __init__(self, reason: str, message: str, release_confirmed: bool | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.release_confirmed = release_confirmed
