"""The narrow interface between the companion and a vehicle.

Everything above ``selfosc_mav.link`` talks to a vehicle only through :class:`VehicleLink`, or through the
narrowest of its roles a piece of code needs: :class:`VehicleStatusSource` (who and how is the vehicle),
:class:`VehicleCommands` (mode, arming, hold targets), :class:`TelemetrySource` (stream rates and per-axis
samples), :class:`OverrideChannel` (RC override and its echo) and :class:`ParameterAccess` (the parameter
protocol). There are two implementations: :class:`selfosc_mav.link.mavlink.MavlinkLink` (pymavlink, real
UDP/TCP/serial) and the test fake ``tests.support.fake_link.FakeLink`` (in-process vehicle for unit tests).
Wire-level rules are in ``docs/contracts.md``.

Conventions: vehicle time in seconds from the vehicle's own timestamps (``time_boot_ms``); timeouts in
seconds of host monotonic time; SI units and radians; heave measured as height above the origin,
**up positive** (= −depth). Nothing here returns ``None`` on timeout: it raises
:class:`selfosc_mav.errors.LinkTimeoutError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from selfosc_mav.axes import Axis

if TYPE_CHECKING:
    from selfosc_mav.link.params import ParamReads

#: ArduSub custom mode numbers (ArduSub/mode.h).
MODE_STABILIZE = 0
MODE_ACRO = 1
MODE_ALT_HOLD = 2
MODE_AUTO = 3
MODE_GUIDED = 4
MODE_SURFACE = 9
MODE_POSHOLD = 16
MODE_MANUAL = 19

PWM_NEUTRAL_US = 1500
PWM_HALF_RANGE_US = 400


def heartbeat_loss_s(link_timeout_s: float) -> float:
    """How long the vehicle's HEARTBEAT may be silent [s] before the link counts as lost, for a link timeout
    ``link_timeout_s`` [s] that telemetry (tens of Hz) is held to.

    ArduSub sends HEARTBEAT at 1 Hz, so 3 s is only three of them: a link losing 20 % of its datagrams loses
    three in a row about once a minute (0.2³ per beat) while telemetry still flows. Twice the link timeout
    (six in a row, 0.2⁶ ≈ 6e-5 per beat: once in about four hours) tells a lost link from a lossy one.
    """
    return 2.0 * link_timeout_s


def command_to_pwm(command: float) -> int:
    """Normalized command u in [-1, 1] to RC PWM in µs (1500 + 400·u, rounded, clamped to 1100..1900)."""
    clamped = max(-1.0, min(1.0, command))
    return round(PWM_NEUTRAL_US + PWM_HALF_RANGE_US * clamped)


def pwm_to_command(pwm_us: int) -> float:
    """RC PWM in µs to the normalized command it stands for."""
    return (pwm_us - PWM_NEUTRAL_US) / PWM_HALF_RANGE_US


@dataclass(frozen=True)
class VehicleIdentity:
    """Who answered: MAVLink system/component id and what its HEARTBEAT says it is."""

    system_id: int
    component_id: int
    mav_type: int
    autopilot: int


@dataclass(frozen=True)
class VehicleStatus:
    """The latest vehicle HEARTBEAT, as the link last saw it."""

    armed: bool
    custom_mode: int
    system_status: int
    heartbeat_age_s: float
    """Host seconds since the last vehicle HEARTBEAT arrived."""


@dataclass(frozen=True)
class Sample:
    """One measurement of an axis, stamped with vehicle time.

    For yaw: ``value`` is heading [rad] in (−π, π], ``rate`` the yaw rate [rad/s].
    For heave: ``value`` is height [m] (up positive, = −depth), ``rate`` the vertical speed [m/s], up positive.
    """

    time_s: float
    value: float
    rate: float


@dataclass(frozen=True)
class ChannelEcho:
    """One RC_CHANNELS report of an RC input channel, stamped with vehicle time: the override as the vehicle
    applies it (ArduPilot reports the overridden value), which times the command path of the loop."""

    time_s: float
    pwm_us: int


@runtime_checkable
class VehicleStatusSource(Protocol):
    """Who the vehicle is and how it is: identity, latest heartbeat state, closing the link."""

    @property
    def identity(self) -> VehicleIdentity:
        """The vehicle this link talks to (chosen when the link connected)."""
        ...

    def status(self) -> VehicleStatus:
        """Latest heartbeat state.

        Raises LinkTimeoutError if no heartbeat was ever seen, or if the last one is older than the link's
        heartbeat timeout (MavlinkLink: ``heartbeat_timeout_s``, default 6 s; FakeLink: after an injected link
        drop), so "the link is lost" has one signal whichever link is used.
        """
        ...

    def close(self) -> None:
        """Release anything still overridden, stop the GCS heartbeat, close the connection."""
        ...


@runtime_checkable
class VehicleCommands(Protocol):
    """Flight mode, arming and the hold modes' targets."""

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> None:
        """Change flight mode and wait until the HEARTBEAT shows it (CommandRejectedError if refused)."""
        ...

    def arm(self, timeout_s: float = 5.0) -> None:
        """Arm and wait for the armed flag in HEARTBEAT (CommandRejectedError if refused)."""
        ...

    def disarm(self, timeout_s: float = 5.0) -> None:
        """Disarm and wait for the armed flag to clear."""
        ...

    def set_heading_target(self, heading_rad: float) -> None:
        """Heading target for the hold modes (SET_ATTITUDE_TARGET, yaw only, THROTTLE_IGNORE); no ACK exists."""
        ...

    def set_depth_target(self, depth_m: float) -> None:
        """Depth target in ALT_HOLD (SET_POSITION_TARGET_GLOBAL_INT alt = −depth_m); no ACK exists."""
        ...

    def request_depth_frame(self, rate_hz: float = 10.0, timeout_s: float = 2.0) -> bool:
        """Start following the vehicle's home-vs-EKF-origin depth offset, so depth targets are sent in the frame
        ArduSub's ALT_HOLD takes them in; returns whether the vehicle agreed to stream what it needs."""
        ...

    def depth_offset_m(self) -> float | None:
        """The home-vs-EKF-origin depth offset now [m] (relative_alt + LOCAL_POSITION_NED.z), None if unknown."""
        ...


@runtime_checkable
class TelemetrySource(Protocol):
    """Telemetry stream rates and the per-axis measurement samples."""

    def request_rate(self, message: str, rate_hz: float) -> None:
        """Ask for ``message`` at ``rate_hz`` (SET_MESSAGE_INTERVAL, falling back to REQUEST_DATA_STREAM)."""
        ...

    def measure_rate(self, message: str, duration_s: float) -> float:
        """The rate the vehicle sends ``message`` at [Hz], from ``duration_s`` of vehicle time (wall-clock
        bounded): one over the median spacing of the vehicle timestamps, so random datagram loss does not lower
        it and a real slow-down (a router resetting stream rates) does."""
        ...

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        """Block until a sample with a newer vehicle timestamp than the last one returned for ``axis``.

        Samples are queued (none dropped between calls, oldest first), so a caller that answers each one
        keeps lock-step with the simulator. Queueing for an axis starts at the first ``next_sample`` or
        ``flush_samples`` call for it; call :meth:`flush_samples` to drop a backlog (e.g. after a pause) and
        start from the next sample to arrive. Raises LinkTimeoutError if none arrives within ``timeout_s``.
        """
        ...

    def flush_samples(self, axis: Axis) -> int:
        """Discard every queued sample of ``axis`` (and start queueing it); returns how many were dropped."""
        ...


@runtime_checkable
class OverrideChannel(Protocol):
    """RC override: send, confirmed release, and the vehicle's echo of the channels."""

    def send_override(self, channels: Mapping[int, int]) -> None:
        """RC_CHANNELS_OVERRIDE with PWM [µs] for the given 1-based channels (1..18); others left as they are.

        A value of 0 releases that channel. While any channel is held the link keeps the override alive
        (resends the last values when none went out for 0.5 s of wall time) and releases it on close().
        """
        ...

    def release_override(self, channels: Iterable[int]) -> bool:
        """Release ``channels``: neutral until the vehicle's RC_CHANNELS echo shows neutral on every one of
        them (at a vehicle time after the release began), then 0 (release to the RC receiver).

        Returns True when confirmed, False when not within the link's deadline (then the vehicle may still
        apply the last override: ArduSub without an RC receiver latches it; logged as an error). Bounded in
        time, never raises (also not on a dead link).
        """
        ...

    def channel_echoes(self, channel: int) -> list[ChannelEcho]:
        """RC_CHANNELS reports of ``channel`` (1..18) received since the last call for it, oldest first.

        Collection of a channel starts at the first call (which returns what arrived since, usually nothing).
        Empty if the vehicle sends no RC_CHANNELS; ask for them with :meth:`request_rate`.
        """
        ...

    @property
    def held_overrides(self) -> dict[int, int]:
        """Channels this link currently overrides, with the last PWM sent [µs]."""
        ...


@runtime_checkable
class ParameterAccess(Protocol):
    """The parameter protocol: read by name (one or several), read the full list, verified write."""

    def read_param(self, name: str, timeout_s: float = 5.0) -> float:
        """Read one parameter, re-requesting within ``timeout_s``.

        Raises ParameterMissingError when the vehicle said it has no such parameter (PARAM_ERROR), and
        ParameterTimeoutError when nothing answered (never proof of absence: ArduSub ≤ 4.6 ignores unknown
        names; :func:`selfosc_mav.link.params.param_presence` decides presence).
        """
        ...

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0) -> ParamReads:
        """Read several parameters by name at once, every unanswered name re-requested until answered
        (PARAM_VALUE or PARAM_ERROR) or ``timeout_s``. Never raises for one name: each ends up in the
        result's ``values``, ``errors`` (MAV_PARAM_ERROR code) or ``unanswered``."""
        ...

    def read_all_params(self, timeout_s: float = 60.0) -> dict[str, float]:
        """Read the full parameter list (PARAM_REQUEST_LIST, re-requesting missing indices); raises
        ParameterTimeoutError if it cannot be completed."""
        ...

    def write_param(self, name: str, value: float, retries: int = 7, timeout_s: float = 1.0) -> float:
        """PARAM_SET, wait for the PARAM_VALUE echo and compare within float32 tolerance; returns the stored
        value. Retries; then ParameterTimeoutError when no echo ever came (the write may or may not have been
        applied), ParameterError naming the parameter, the value sent and what came back otherwise."""
        ...


@runtime_checkable
class LockstepProbe(Protocol):
    """Optional role: can the link tell a lock-step simulator from a vehicle (docs/contracts.md, "Lock-step")?

    A link without it is taken for a vehicle."""

    def lockstep_simulator(self, timeout_s: float = 1.5) -> bool:
        """True only when the vehicle advertised itself as the bundled simulator in lock-step."""
        ...


@runtime_checkable
class VehicleLink(VehicleStatusSource, VehicleCommands, TelemetrySource, OverrideChannel, ParameterAccess, Protocol):
    """What the experiment and the tuning pipeline need from a vehicle: every role at once."""
