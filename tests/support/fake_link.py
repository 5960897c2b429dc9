"""FakeLink: an in-process vehicle implementing :class:`~selfosc_mav.link.base.VehicleLink` for unit tests.

Test support, not part of the product package (``from tests.support.fake_link import FakeLink, FakePlant``).

Deterministic and as fast as Python: no threads, no sockets, no wall-clock waits. Vehicle time advances only
when the code under test asks for telemetry: by ``1/rate`` per :meth:`FakeLink.next_sample` call (rate = the
rate requested for the axis' message, default ``sample_rate_hz``, capped by an injected telemetry limit) and
by ``duration_s`` per :meth:`FakeLink.measure_rate` call.

Plant
-----
One plant per axis (:class:`FakePlant`), the paper's model with both drag terms and a bias::

    α ẍ + k_lin ẋ + k_quad |ẋ| ẋ + δ = full_scale · u

integrated by the companion's one plant integrator (:meth:`selfosc_mav.ident.plant.PlantModel.advance`,
classical RK4) in ``substeps`` steps per sample. ``u`` is the normalized command of
the latest RC override on the axis' channel (yaw: RC 4, heave: RC 3; ``u = (pwm − 1500)/400`` clamped to ±1,
docs/contracts.md); a released channel (0) or no override means ``u = 0``; ``u = 0`` while disarmed. The
command sent after sample k acts from the next step on (lock-step loop delay of one sample). Mode has no
effect on the physics (no hold controllers; heading/depth targets are only recorded in :attr:`targets`).
Yaw: x = heading [rad] (the sample value is wrapped to (−π, π]); heave: x = height [m], up positive (the
default heave plant starts at x0 = −2 m, i.e. 2 m deep).

Vehicle state machine
---------------------
Starts disarmed in MANUAL (override with ``armed=``, ``mode=``). :meth:`FakeLink.set_mode` accepts the ArduSub
mode numbers; AUTO, GUIDED, CIRCLE and POSHOLD need ``has_position=True``; other numbers and injected
refusals raise CommandRejectedError with ``MAV_RESULT_FAILED``, like the real link. arm/disarm always
succeed unless a refusal was injected.

Parameters
----------
An in-memory store (``params=``, default :data:`DEFAULT_PARAMS`), each value kept as float32 (integer
parameters, ``int_params=``, as whole numbers). ``write_param`` imitates PARAM_SET + echo + verify with the
real link's rules and error messages; every attempt is logged in :attr:`param_writes`.

Fault injection (all deterministic, in vehicle time)
----------------------------------------------------
==============================================  =====================================================
``inject_link_drop(after_samples=N)``           the (N+1)-th ``next_sample`` and everything after raise
                                                LinkTimeoutError (``status`` too); release never raises
``inject_link_drop(at_time_s=T)``               same, once vehicle time would pass T
``inject_link_drop()``                          drop now
``inject_mode_change(at_time_s=T, mode=m)``     the pilot switches to mode m at T
``inject_disarm(at_time_s=T)``                  the pilot disarms at T
``inject_pilot(ch, pwm, at_time_s=T, ...)``      a second GCS (the pilot) overrides channel ch with pwm
                                                at T (and every ``every_s`` until ``until_s``): the latest
                                                override wins, as in ArduSub, so it acts and shows in the
                                                echo until the next override of ours replaces it
``inject_param_no_echo(name, store=False)``     PARAM_SET of ``name`` is never echoed
``inject_param_echo(name, value)``              PARAM_SET of ``name`` is echoed (and stored) as ``value``
``inject_param_missing(name)``                  the vehicle does not have ``name`` (read →
                                                ParameterMissingError, as PARAM_ERROR; write → no echo)
``inject_param_unanswered(name)``               reads of ``name`` are never answered
                                                (ParameterTimeoutError; it is in the full list)
``inject_release_unconfirmed()``                ``release_override`` sends neutral and 0 but the echo
                                                never confirms it: returns False
``inject_telemetry_rate_limit(rate_hz)``        telemetry never faster than ``rate_hz``
``inject_telemetry_rate_limit(r, measurements=n)``  only for the next ``n`` ``measure_rate`` calls (a
                                                rate request that took effect late)
``inject_arm_refusal(text)``                    arm refused (FAILED) with a PreArm text
``inject_mode_refusal(mode)``                   that mode refused (FAILED)
``inject_rate_request_unanswered()``            SET_MESSAGE_INTERVAL unanswered: request_rate falls
                                                back to REQUEST_DATA_STREAM (recorded)
==============================================  =====================================================

Records for assertions: :attr:`overrides` (every override sent, with vehicle time; release = a 1500 record
then a 0 record), :meth:`was_released`, :attr:`held_overrides`, :attr:`events`, :attr:`rate_requests`,
:attr:`param_writes`, :attr:`targets`, :attr:`time_s`, :attr:`plants`.

Example
-------
>>> from tests.support.fake_link import FakeLink, FakePlant
>>> link = FakeLink(yaw=FakePlant(alpha=5.0, k_lin=10.0, full_scale=20.0), sample_rate_hz=50.0)
>>> link.arm(); link.set_mode(19)
>>> link.inject_link_drop(after_samples=100)
>>> link.send_override({4: 1700})
>>> s = link.next_sample("yaw", timeout_s=1.0)
>>> round(s.time_s, 3)
0.02
>>> link.release_override([4]) and link.was_released([4])
True
"""

from __future__ import annotations

import logging
import math
import random
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import TracebackType

from selfosc_mav.axes import AXES, Axis, spec
from selfosc_mav.errors import (
    CommandRejectedError,
    ConfigError,
    LinkError,
    LinkTimeoutError,
    ParameterError,
    ParameterMissingError,
    ParameterTimeoutError,
)
from selfosc_mav.ident.plant import PlantModel
from selfosc_mav.link.base import (
    MODE_ACRO,
    MODE_ALT_HOLD,
    MODE_AUTO,
    MODE_GUIDED,
    MODE_MANUAL,
    MODE_POSHOLD,
    MODE_STABILIZE,
    MODE_SURFACE,
    PWM_NEUTRAL_US,
    ChannelEcho,
    Sample,
    VehicleIdentity,
    VehicleStatus,
    pwm_to_command,
)
from selfosc_mav.link.override import RELEASE, validate_override
from selfosc_mav.link.params import ParamReads, float32, values_match

log = logging.getLogger(__name__)

MODE_CIRCLE = 7
MODE_MOTOR_DETECT = 20
MODE_SURFTRAK = 21
KNOWN_MODES = frozenset(
    {
        MODE_STABILIZE,
        MODE_ACRO,
        MODE_ALT_HOLD,
        MODE_AUTO,
        MODE_GUIDED,
        MODE_CIRCLE,
        MODE_SURFACE,
        MODE_POSHOLD,
        MODE_MANUAL,
        MODE_MOTOR_DETECT,
        MODE_SURFTRAK,
    }
)
POSITION_MODES = frozenset({MODE_AUTO, MODE_GUIDED, MODE_CIRCLE, MODE_POSHOLD})

#: Default parameter store: ArduSub-flavoured names (≤ 4.6 era) plus the simulator's I-PD dialect.
DEFAULT_PARAMS: dict[str, float] = {
    "SYSID_THISMAV": 1,
    "SYSID_MYGCS": 255,
    "FS_GCS_ENABLE": 2,
    "FS_GCS_TIMEOUT": 5.0,
    "RC_OVERRIDE_TIME": 3.0,
    "RCMAP_THROTTLE": 3,
    "RCMAP_YAW": 4,
    "ATC_ANG_YAW_P": 6.0,
    "ATC_RAT_YAW_P": 0.18,
    "ATC_RAT_YAW_I": 0.018,
    "ATC_RAT_YAW_D": 0.0,
    "ATC_RAT_YAW_IMAX": 0.222,
    "PSC_POSZ_P": 3.0,
    "PSC_VELZ_P": 8.0,
    "PSC_ACCZ_P": 0.5,
    "PSC_ACCZ_I": 0.1,
    "IPD_ENABLE": 1,
    "IPD_YAW_KI": 0.0,
    "IPD_YAW_KP": 0.0,
    "IPD_YAW_KD": 0.0,
    "IPD_YAW_KNL": 0.0,
    "IPD_YAW_RLIM": 0.0,
    "IPD_YAW_FF": 0.0,
    "IPD_Z_KI": 0.0,
    "IPD_Z_KP": 0.0,
    "IPD_Z_KD": 0.0,
    "IPD_Z_KNL": 0.0,
    "IPD_Z_RLIM": 0.0,
    "IPD_Z_FF": 0.0,
}
#: Integer-typed parameters of :data:`DEFAULT_PARAMS`.
DEFAULT_INT_PARAMS = frozenset(
    {"SYSID_THISMAV", "SYSID_MYGCS", "FS_GCS_ENABLE", "RCMAP_THROTTLE", "RCMAP_YAW", "IPD_ENABLE"}
)

#: Heartbeat-like rate the fake reports for messages that are not a measurement message [Hz].
_OTHER_MESSAGE_RATE_HZ = 10.0
#: The messages the axes are measured from (they come at ``sample_rate_hz`` by default).
_MEASUREMENT_MESSAGES = frozenset(s.measurement_message for s in AXES.values())
#: MAV_PARAM_ERROR_DOES_NOT_EXIST, the PARAM_ERROR code a vehicle answers for a name it does not have.
_PARAM_ERROR_DOES_NOT_EXIST = 1
#: Vehicle-time comparisons tolerate float accumulation (0.1 added ten times is not 1.0).
_TIME_EPS_S = 1e-9


@dataclass
class FakePlant:
    """One axis: α ẍ + k_lin ẋ + k_quad|ẋ|ẋ + δ = full_scale·u (paper eqs. (1), (2), (15)).

    Units: yaw x [rad], α [N·m·s²/rad], full_scale [N·m]; heave x [m, up positive], α [kg], full_scale [N].
    ``noise_std`` is white measurement noise on the sample value (seeded, deterministic).
    """

    alpha: float = 10.0
    k_lin: float = 20.0
    k_quad: float = 0.0
    delta: float = 0.0
    full_scale: float = 20.0
    x0: float = 0.0
    v0: float = 0.0
    noise_std: float = 0.0
    x: float = field(init=False)
    v: float = field(init=False)

    def __post_init__(self) -> None:
        if self.alpha <= 0:
            raise ConfigError(f"FakePlant alpha must be > 0, got {self.alpha}")
        self.x = self.x0
        self.v = self.v0

    @property
    def model(self) -> PlantModel:
        """The plant as the companion's one integrator sees it (force in N or N·m)."""
        return PlantModel(alpha=self.alpha, k_lin=self.k_lin, k_quad=self.k_quad, delta=self.delta)

    def step(self, u: float, dt: float, substeps: int) -> None:
        """Advance by ``dt`` seconds with command ``u`` held: force ``full_scale·u`` (PlantModel.advance, RK4)."""
        self.x, self.v = self.model.advance(self.x, self.v, self.full_scale * u, dt, substeps)


@dataclass(frozen=True)
class OverrideRecord:
    """One RC_CHANNELS_OVERRIDE the code under test sent (``channels``: PWM [µs], 0 = release)."""

    time_s: float
    channels: dict[int, int]
    delivered: bool


@dataclass(frozen=True)
class ParamWrite:
    """One PARAM_SET attempt: value sent (float32) and the echo (None = no echo)."""

    name: str
    sent: float
    echoed: float | None


class FakeLink:
    """In-process VehicleLink with a plant per axis, a vehicle state machine and fault hooks.

    Parameters
    ----------
    yaw, heave : FakePlant, optional
        The plants (defaults: ``FakePlant()`` and ``FakePlant(x0=-2.0)``).
    sample_rate_hz : float
        Default rate of every message [Hz] until ``request_rate`` changes it.
    substeps : int
        Integration steps per sample.
    params : mapping, optional
        Initial parameter store (default :data:`DEFAULT_PARAMS`).
    int_params : iterable of str, optional
        Which parameters are integer-typed (default: those of :data:`DEFAULT_INT_PARAMS` present).
    armed, mode : initial state (disarmed, MANUAL).
    has_position : bool
        Whether position-needing modes (AUTO, GUIDED, CIRCLE, POSHOLD) are accepted.
    channel_map : mapping
        RC channel per axis (default yaw 4, heave 3).
    start_time_s : float
        Vehicle time before the first sample [s].
    seed : int
        Seed of the measurement-noise generator.
    rc_channels : bool
        Whether the vehicle reports RC_CHANNELS (the override echo, one report per sample); default True.
    """

    def __init__(
        self,
        *,
        yaw: FakePlant | None = None,
        heave: FakePlant | None = None,
        sample_rate_hz: float = 50.0,
        substeps: int = 10,
        params: Mapping[str, float] | None = None,
        int_params: Iterable[str] | None = None,
        armed: bool = False,
        mode: int = MODE_MANUAL,
        has_position: bool = False,
        channel_map: Mapping[Axis, int] | None = None,
        start_time_s: float = 0.0,
        seed: int = 0,
        identity: VehicleIdentity | None = None,
        rc_channels: bool = True,
        lockstep: bool = True,
    ) -> None:
        if sample_rate_hz <= 0:
            raise ConfigError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        if substeps < 1:
            raise ConfigError(f"substeps must be >= 1, got {substeps}")
        self.plants: dict[Axis, FakePlant] = {
            Axis.YAW: yaw if yaw is not None else FakePlant(),
            Axis.HEAVE: heave if heave is not None else FakePlant(x0=-2.0),
        }
        self.sample_rate_hz = sample_rate_hz
        self.substeps = substeps
        self.channel_map: dict[Axis, int] = dict(channel_map or {a: s.default_channel for a, s in AXES.items()})
        self.has_position = has_position
        self.lockstep = lockstep
        """What :meth:`lockstep_simulator` answers: True, the FakeLink steps with our samples like the lock-step
        simulator; False plays a vehicle (the verification step then holds no override)."""
        self._identity = identity or VehicleIdentity(system_id=1, component_id=1, mav_type=12, autopilot=3)
        self._lock = threading.RLock()
        self._rng = random.Random(seed)

        store = dict(DEFAULT_PARAMS if params is None else params)
        ints = set(DEFAULT_INT_PARAMS if int_params is None else int_params)
        self._int_params: set[str] = {n for n in ints if n in store}
        self._params: dict[str, float] = {
            n: float(round(v)) if n in self._int_params else float32(v) for n, v in store.items()
        }

        self.time_s = float(start_time_s)
        self.armed = armed
        self.mode = int(mode)
        self.samples_emitted = 0
        self._rc: dict[int, int] = {}
        self._rates: dict[str, float] = {}
        self._closed = False
        self.rc_channels = rc_channels
        self._echoes: dict[int, list[ChannelEcho]] = {}

        # faults
        self._drop_after_samples: int | None = None
        self._drop_at_time_s: float | None = None
        self._dropped = False
        self._scheduled: list[tuple[float, str, int]] = []  # (time, "mode"|"disarm", value)
        self._no_echo: dict[str, bool] = {}
        self._echo_value: dict[str, float] = {}
        self._missing: set[str] = set()
        self._unanswered: set[str] = set()
        self._release_unconfirmed = False
        self.release_outcomes: list[bool] = []
        self._rate_limit_hz: float | None = None
        self._rate_limit_measurements: int | None = None  # None: for ever
        self._arm_refusal: str | None = None
        self._refused_modes: set[int] = set()
        self._interval_unanswered = False

        # records
        self.overrides: list[OverrideRecord] = []
        self.events: list[tuple[float, str]] = []
        self.rate_requests: list[tuple[str, float, str]] = []
        self.param_writes: list[ParamWrite] = []
        self.targets: list[tuple[float, str, float]] = []

    # ------------------------------------------------------------------ fault injection
    def inject_link_drop(self, after_samples: int | None = None, at_time_s: float | None = None) -> None:
        """Drop the link once ``after_samples`` samples in total have been returned, or once vehicle time
        would pass ``at_time_s`` (whichever comes first); with neither argument, drop now."""
        with self._lock:
            if after_samples is None and at_time_s is None:
                self._drop("injected link drop")
                return
            self._drop_after_samples = after_samples
            self._drop_at_time_s = at_time_s

    def inject_mode_change(self, at_time_s: float, mode: int) -> None:
        """The pilot switches the vehicle to ``mode`` when vehicle time reaches ``at_time_s``."""
        with self._lock:
            self._scheduled.append((float(at_time_s), "mode", int(mode)))
            self._scheduled.sort()

    def inject_disarm(self, at_time_s: float) -> None:
        """The pilot disarms the vehicle when vehicle time reaches ``at_time_s``."""
        with self._lock:
            self._scheduled.append((float(at_time_s), "disarm", 0))
            self._scheduled.sort()

    def inject_pilot(self, channel: int, pwm_us: int, at_time_s: float, every_s: float | None = None,
                     until_s: float | None = None) -> None:
        """A pilot's RC override (or joystick) on ``channel``: ``pwm_us`` at ``at_time_s`` [vehicle s], then
        every ``every_s`` until ``until_s`` (default: once). Not recorded in :attr:`overrides` (not ours)."""
        validate_override({channel: pwm_us})
        times = [float(at_time_s)]
        if every_s is not None and every_s > 0 and until_s is not None:
            n = math.floor((until_s - at_time_s) / every_s + _TIME_EPS_S)
            times = [at_time_s + k * every_s for k in range(n + 1)]
        with self._lock:
            self._scheduled.extend((t, f"pilot:{int(channel)}", int(pwm_us)) for t in times)
            self._scheduled.sort()

    def inject_param_no_echo(self, name: str, store: bool = False) -> None:
        """PARAM_SET of ``name`` is never echoed (the value is stored only if ``store``)."""
        self._no_echo[name] = store

    def inject_param_echo(self, name: str, value: float) -> None:
        """PARAM_SET of ``name`` stores and echoes ``value`` instead of the value sent (e.g. clamping)."""
        self._echo_value[name] = float(value)

    def inject_param_missing(self, name: str) -> None:
        """The vehicle does not have ``name`` (read → ParameterMissingError, write → no echo)."""
        self._missing.add(name)

    def inject_param_unanswered(self, name: str) -> None:
        """Reads of ``name`` by name are never answered (ParameterTimeoutError); the full list has it."""
        self._unanswered.add(name)

    def inject_release_unconfirmed(self) -> None:
        """Every later ``release_override`` is not confirmed by the echo: it still records neutral then 0,
        and returns False (as MavlinkLink does when no RC_CHANNELS report shows neutral in time)."""
        self._release_unconfirmed = True

    def inject_telemetry_rate_limit(self, rate_hz: float, measurements: int | None = None) -> None:
        """Telemetry never arrives faster than ``rate_hz``, whatever is requested; with ``measurements``, only
        until that many ``measure_rate`` calls have seen it."""
        if rate_hz <= 0:
            raise ConfigError(f"rate limit must be > 0, got {rate_hz}")
        self._rate_limit_hz = float(rate_hz)
        self._rate_limit_measurements = measurements

    def inject_arm_refusal(self, text: str = "PreArm: injected refusal") -> None:
        """``arm()`` is answered MAV_RESULT_FAILED with ``text``; ``None`` clears it."""
        self._arm_refusal = text

    def inject_mode_refusal(self, mode: int) -> None:
        """``set_mode(mode)`` is answered MAV_RESULT_FAILED."""
        self._refused_modes.add(int(mode))

    def inject_rate_request_unanswered(self) -> None:
        """SET_MESSAGE_INTERVAL gets no answer; request_rate records the REQUEST_DATA_STREAM fallback."""
        self._interval_unanswered = True

    # ------------------------------------------------------------------ records / inspection
    @property
    def held_overrides(self) -> dict[int, int]:
        """Channels currently overridden (delivered, non-zero), with PWM [µs]."""
        with self._lock:
            return dict(self._rc)

    @property
    def params(self) -> dict[str, float]:
        """Copy of the parameter store (what a read-back would give)."""
        with self._lock:
            return {n: v for n, v in self._params.items() if n not in self._missing}

    @property
    def link_dropped(self) -> bool:
        """Whether an injected drop has happened."""
        return self._dropped

    def override_values(self, channel: int) -> list[int]:
        """Every value sent on ``channel``, in order (0 = release)."""
        return [r.channels[channel] for r in self.overrides if channel in r.channels]

    def was_released(self, channels: Iterable[int]) -> bool:
        """True if, for every channel, the last two values sent were neutral (1500) and then 0."""
        for ch in channels:
            values = self.override_values(ch)
            if len(values) < 2 or values[-2:] != [PWM_NEUTRAL_US, RELEASE]:
                return False
        return True

    def command(self, axis: Axis) -> float:
        """The normalized command currently acting on ``axis`` (0 when disarmed or released)."""
        pwm = self._rc.get(self.channel_map[axis], 0)
        if not self.armed or pwm == 0:
            return 0.0
        return max(-1.0, min(1.0, pwm_to_command(pwm)))

    # ------------------------------------------------------------------ internals
    def _drop(self, why: str) -> None:
        if not self._dropped:
            self._dropped = True
            self.events.append((self.time_s, f"link dropped: {why}"))
            log.info("FakeLink: link dropped at t=%.3f s (%s)", self.time_s, why)

    def _check_alive(self, what: str) -> None:
        if self._closed:
            raise LinkError(f"FakeLink is closed ({what})")
        if self._dropped:
            raise LinkTimeoutError(f"{what}: no answer from the vehicle (FakeLink link dropped at {self.time_s:.3f} s)")

    def _rate(self, message: str) -> float:
        default = self.sample_rate_hz if message in _MEASUREMENT_MESSAGES else _OTHER_MESSAGE_RATE_HZ
        rate = self._rates.get(message, default)
        if self._rate_limit_hz is not None:
            rate = min(rate, self._rate_limit_hz)
        return rate

    def _advance(self, dt: float) -> None:
        """Advance vehicle time by ``dt``, applying scheduled pilot events at their times."""
        end = self.time_s + dt
        while self._scheduled and self._scheduled[0][0] <= end + _TIME_EPS_S:
            t_ev, kind, value = self._scheduled.pop(0)
            if t_ev > self.time_s and t_ev < end:
                self._step_plants(t_ev - self.time_s)
                self.time_s = t_ev
            if kind == "mode":
                self.mode = value
                self.events.append((self.time_s, f"pilot set mode {value}"))
            elif kind.startswith("pilot:"):
                self._rc[int(kind[6:])] = value  # the latest override per channel wins (ardusub-mavlink §3.2)
            else:
                self.armed = False
                self.events.append((self.time_s, "pilot disarmed"))
        if end > self.time_s:
            self._step_plants(end - self.time_s)
        self.time_s = end

    def _step_plants(self, dt: float) -> None:
        for axis, plant in self.plants.items():
            plant.step(self.command(axis), dt, self.substeps)

    # ------------------------------------------------------------------ VehicleLink
    @property
    def identity(self) -> VehicleIdentity:
        return self._identity

    def status(self) -> VehicleStatus:
        with self._lock:
            self._check_alive("status")
            return VehicleStatus(
                armed=self.armed, custom_mode=self.mode, system_status=4 if self.armed else 3, heartbeat_age_s=0.0
            )

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> None:
        with self._lock:
            self._check_alive(f"set mode {custom_mode}")
            mode = int(custom_mode)
            if (
                mode in self._refused_modes
                or mode not in KNOWN_MODES
                or (mode in POSITION_MODES and not self.has_position)
            ):
                raise CommandRejectedError(
                    f"set mode {mode}: vehicle 1/1 answered MAV_CMD_DO_SET_MODE with MAV_RESULT_FAILED"
                )
            self.mode = mode
            self.events.append((self.time_s, f"mode {mode}"))

    def arm(self, timeout_s: float = 5.0) -> None:
        with self._lock:
            self._check_alive("arm")
            if self._arm_refusal is not None:
                raise CommandRejectedError(
                    "arm: vehicle 1/1 answered MAV_CMD_COMPONENT_ARM_DISARM with MAV_RESULT_FAILED "
                    f"(vehicle said: {self._arm_refusal})"
                )
            self.armed = True
            self.events.append((self.time_s, "armed"))

    def disarm(self, timeout_s: float = 5.0) -> None:
        with self._lock:
            self._check_alive("disarm")
            self.armed = False
            self.events.append((self.time_s, "disarmed"))

    def request_rate(self, message: str, rate_hz: float) -> None:
        with self._lock:
            self._check_alive(f"request_rate {message}")
            how = "REQUEST_DATA_STREAM" if self._interval_unanswered else "SET_MESSAGE_INTERVAL"
            self._rates[message.upper()] = float(rate_hz) if rate_hz > 0 else 0.0
            self.rate_requests.append((message.upper(), float(rate_hz), how))

    def measure_rate(self, message: str, duration_s: float) -> float:
        """Advances vehicle time by ``duration_s`` (plants integrate) and returns the effective rate."""
        with self._lock:
            self._check_alive(f"measure_rate {message}")
            self._advance(duration_s)
            rate = self._rate(message.upper())
            if self._rate_limit_measurements is not None:
                self._rate_limit_measurements -= 1
                if self._rate_limit_measurements <= 0:
                    self._rate_limit_hz = self._rate_limit_measurements = None
            return rate

    def next_sample(self, axis: Axis, timeout_s: float) -> Sample:
        with self._lock:
            if axis not in self.plants:
                raise ConfigError(f"unknown axis {axis!r} (yaw or heave)")
            self._check_alive(f"next_sample {axis}")
            message = spec(axis).measurement_message
            rate = self._rate(message)
            if rate <= 0:
                raise LinkTimeoutError(f"no {message} sample within {timeout_s:g} s (rate 0)")
            dt = 1.0 / rate
            if self._drop_after_samples is not None and self.samples_emitted >= self._drop_after_samples:
                self._drop(f"after {self.samples_emitted} samples")
            if self._drop_at_time_s is not None and self.time_s + dt > self._drop_at_time_s + _TIME_EPS_S:
                self._drop(f"at vehicle time {self._drop_at_time_s:g} s")
            self._check_alive(f"next_sample {axis}")
            self._advance(dt)
            self.samples_emitted += 1
            if self.rc_channels:  # one RC_CHANNELS per sample: what the vehicle applied up to now
                for ch, echoes in self._echoes.items():
                    echoes.append(ChannelEcho(self.time_s, self._rc.get(ch, 0)))
            plant = self.plants[axis]
            value = plant.x + (self._rng.gauss(0.0, plant.noise_std) if plant.noise_std > 0 else 0.0)
            value = spec(axis).wrap(value)
            return Sample(time_s=self.time_s, value=value, rate=plant.v)

    def flush_samples(self, axis: Axis) -> int:
        """Samples are generated on demand, so nothing is ever queued: returns 0."""
        return 0

    def channel_echoes(self, channel: int) -> list[ChannelEcho]:
        """The RC_CHANNELS reports of ``channel`` since the last call: one per sample (none with
        ``rc_channels=False``), showing the override applied (0 = none)."""
        if not 1 <= channel <= 18:
            raise ConfigError(f"RC channel must be 1..18, got {channel!r}")
        with self._lock:
            echoes = self._echoes.setdefault(channel, [])
            out = list(echoes)
            echoes.clear()
            return out

    def send_override(self, channels: Mapping[int, int]) -> None:
        with self._lock:
            if self._closed:
                raise LinkError("FakeLink is closed (send_override)")
            values = validate_override(channels)
            self._record_override(values)

    def _record_override(self, values: dict[int, int]) -> None:
        delivered = not self._dropped
        self.overrides.append(OverrideRecord(self.time_s, dict(values), delivered))
        if delivered:
            for ch, pwm in values.items():
                if pwm == RELEASE:
                    self._rc.pop(ch, None)
                else:
                    self._rc[ch] = pwm

    def release_override(self, channels: Iterable[int]) -> bool:
        """Records neutral then 0 and returns whether the release counts as confirmed: True, unless the link
        dropped or :meth:`inject_release_unconfirmed` was called. Never raises."""
        with self._lock:
            chans = sorted({int(c) for c in channels})
            if not chans:
                return True
            for value in (PWM_NEUTRAL_US, RELEASE):
                try:
                    self._record_override(validate_override({c: value for c in chans}))
                except Exception as exc:  # never raises
                    log.error("FakeLink release of %s failed: %s", chans, exc)
            confirmed = not self._dropped and not self._release_unconfirmed
            if self._dropped:
                log.warning("FakeLink: release of %s sent on a dropped link", chans)
            if not confirmed:
                log.error("FakeLink: release of %s not confirmed; the vehicle may still apply the last override", chans)
            self.release_outcomes.append(confirmed)
            return confirmed

    def set_heading_target(self, heading_rad: float) -> None:
        with self._lock:
            self.targets.append((self.time_s, "heading_rad", float(heading_rad)))

    def set_depth_target(self, depth_m: float) -> None:
        with self._lock:
            self.targets.append((self.time_s, "depth_m", float(depth_m)))

    def request_depth_frame(self, rate_hz: float = 10.0, timeout_s: float = 2.0) -> bool:
        return False  # one depth frame only: home and origin coincide

    def lockstep_simulator(self, timeout_s: float = 1.5) -> bool:
        return self.lockstep

    def depth_offset_m(self) -> float | None:
        return None

    def read_param(self, name: str, timeout_s: float = 3.0) -> float:
        with self._lock:
            self._check_alive(f"read {name}")
            if name in self._missing or name not in self._params:
                raise ParameterMissingError(
                    f"vehicle has no parameter {name} (it answered PARAM_ERROR MAV_PARAM_ERROR_DOES_NOT_EXIST)"
                )
            if name in self._unanswered:
                raise ParameterTimeoutError(
                    f"reading {name}: no answer within {timeout_s:g} s (FakeLink: "
                    "injected; the vehicle may still have it)"
                )
            return self._params[name]

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0) -> ParamReads:
        """Several reads by name at once, with :meth:`read_param`'s rules: a present name is answered, a
        missing one (``inject_param_missing`` or not in the store) is answered PARAM_ERROR DOES_NOT_EXIST, an
        ``inject_param_unanswered`` one stays unanswered. One request per name (nothing is lost here)."""
        wanted = list(dict.fromkeys(names))
        for n in wanted:
            if not n or len(n) > 16:
                raise ConfigError(f"parameter name {n!r} is not 1..16 characters")
        with self._lock:
            self._check_alive("read parameters")
            out = ParamReads(requests=len(wanted))
            for n in wanted:
                if n in self._missing or n not in self._params:
                    out.errors[n] = _PARAM_ERROR_DOES_NOT_EXIST
                elif n in self._unanswered:
                    out.unanswered.append(n)
                else:
                    out.values[n] = self._params[n]
            return out

    def read_all_params(self, timeout_s: float = 30.0) -> dict[str, float]:
        with self._lock:
            self._check_alive("read all parameters")
            return self.params

    def write_param(self, name: str, value: float, retries: int = 3, timeout_s: float = 2.0) -> float:
        with self._lock:
            if not math.isfinite(value):
                raise ParameterError(f"refusing to write {name} = {value!r} (not finite)")
            if name in self._int_params and float(value) != round(value):
                raise ParameterError(f"{name} is an integer parameter; cannot store {value!r}")
            sent = float32(value)
            attempts = 1 + max(0, retries)
            outcome = "no echo"
            for _ in range(attempts):
                self._check_alive(f"write {name}")
                if name in self._missing or name not in self._params:
                    self.param_writes.append(ParamWrite(name, sent, None))
                    outcome = "no echo"
                    continue
                if name in self._no_echo:
                    if self._no_echo[name]:
                        self._params[name] = self._stored(name, sent)
                    self.param_writes.append(ParamWrite(name, sent, None))
                    outcome = "no echo"
                    continue
                stored = self._stored(name, self._echo_value.get(name, sent))
                self._params[name] = stored
                self.param_writes.append(ParamWrite(name, sent, stored))
                if values_match(sent, stored, 6 if name in self._int_params else 9):
                    return stored
                outcome = f"vehicle stored {stored!r}"
            if outcome == "no echo":
                raise ParameterTimeoutError(
                    f"write of parameter {name} not verified: sent {value!r} (float32 {sent!r}), got no echo "
                    f"after {attempts} attempt(s); the write may or may not have been applied"
                )
            raise ParameterError(
                f"write of parameter {name} not verified: sent {value!r} (float32 {sent!r}), "
                f"got {outcome} after {attempts} attempt(s)"
            )

    def _stored(self, name: str, value: float) -> float:
        return float(math.trunc(value)) if name in self._int_params else float32(value)

    def close(self) -> None:
        """Release anything still overridden (recorded) and refuse further use. Idempotent."""
        with self._lock:
            if self._closed:
                return
            if self._rc:
                self.release_override(list(self._rc))
            self._closed = True

    def __enter__(self) -> FakeLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
