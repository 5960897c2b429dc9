"""Commands to the vehicle: flight mode and arming (confirmed by HEARTBEAT), COMMAND_LONG until its ACK, and
the hold modes' heading and depth targets (no ACK exists for those).

Every command is re-sent within a deadline until the HEARTBEAT confirms it: a lost COMMAND_ACK does not
matter, a duplicate or late one does no harm (see :meth:`VehicleCommander.run_command`).
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from selfosc_mav.axes import wrap_pi
from selfosc_mav.errors import CommandRejectedError, LinkTimeoutError
from selfosc_mav.link.connection import MavlinkConnection
from selfosc_mav.link.depth_frame import DepthFrame, origin_alt
from selfosc_mav.link.heartbeat import VehicleHeartbeat
from selfosc_mav.link.wire import get_before

log = logging.getLogger(__name__)

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
CMD_DO_SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE  # 176
CMD_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM  # 400
CMD_SET_MESSAGE_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
#: What the bundled simulator advertises in AUTOPILOT_VERSION under --lockstep (docs/contracts.md, "Lock-step").
SIM_UID = 0x5E1F05C
LOCKSTEP_MARKER = b"lockstep"
#: ArduPilot answers SET_MODE with a COMMAND_ACK whose command field is the message id 11.
SET_MODE_ACK_COMMAND = mavlink2.MAVLINK_MSG_ID_SET_MODE
RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
RESULT_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS
RESULT_UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED


def result_name(result: int) -> str:
    """MAV_RESULT number → name (e.g. 4 → ``MAV_RESULT_FAILED``)."""
    entry = mavlink2.enums["MAV_RESULT"].get(int(result))
    return str(entry.name) if entry is not None else f"MAV_RESULT({result})"


def command_name(command: int) -> str:
    """MAV_CMD number → name (11 → ``SET_MODE``, the message ArduPilot acknowledges under that number)."""
    if command == SET_MODE_ACK_COMMAND:
        return "SET_MODE"
    entry = mavlink2.enums["MAV_CMD"].get(int(command))
    return str(entry.name) if entry is not None else f"MAV_CMD({command})"


_MODE_NAMES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    7: "CIRCLE",
    9: "SURFACE",
    16: "POSHOLD",
    19: "MANUAL",
    20: "MOTOR_DETECT",
    21: "SURFTRAK",
}


def mode_name(custom_mode: int) -> str:
    """ArduSub mode number → ``"2 (ALT_HOLD)"`` (the number alone if unknown)."""
    name = _MODE_NAMES.get(int(custom_mode))
    return f"{int(custom_mode)} ({name})" if name else str(int(custom_mode))


class VehicleCommander:
    """The :class:`~selfosc_mav.link.base.VehicleCommands` role of a
    :class:`~selfosc_mav.link.mavlink.MavlinkLink`: sent through ``transport``, confirmed by ``heartbeat``."""

    def __init__(self, transport: MavlinkConnection, heartbeat: VehicleHeartbeat) -> None:
        self._transport = transport
        self._heartbeat = heartbeat
        self._t0 = time.monotonic()
        self._depth_frame: DepthFrame | None = None
        self._depth_queue: queue.Queue[Any] | None = None
        self._depth_subscription = ExitStack()
        self._offset_logged: float | None = None
        self._lockstep: bool | None = None
        transport.on_tick(self._drain_depth_frame)

    def _boot_ms(self) -> int:
        """Our ``time_boot_ms`` [ms since the link opened, 32-bit]."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def request_heartbeat(self) -> None:
        """MAV_CMD_REQUEST_MESSAGE(HEARTBEAT), fire and forget: a fresh HEARTBEAT confirms a state change."""
        self._transport.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, [mavlink2.MAVLINK_MSG_ID_HEARTBEAT])

    def lockstep_simulator(self, timeout_s: float = 1.5) -> bool:
        """Whether the vehicle is the bundled simulator in lock-step (its vehicle time waits for our overrides).

        Asked once per link with MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION), re-sent every 0.5 s until
        ``timeout_s``: the simulator answers with uid :data:`SIM_UID` and flight_custom_version
        :data:`LOCKSTEP_MARKER` (docs/contracts.md). A firmware puts its git hash there; no answer is "no".
        """
        if self._lockstep is not None:
            return self._lockstep
        found = False
        deadline = time.monotonic() + timeout_s
        with self._transport.subscribe({"AUTOPILOT_VERSION"}) as q:
            next_send = time.monotonic()
            while True:
                now = time.monotonic()
                if now >= deadline:
                    log.info("no AUTOPILOT_VERSION within %g s: taken for a vehicle, not a lock-step simulator",
                             timeout_s)
                    break
                if now >= next_send:
                    self._transport.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE,
                                                 [mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION])
                    next_send = now + 0.5
                msg = get_before(q, min(deadline, next_send))
                if msg is None:
                    continue
                custom = bytes(bytearray(msg.flight_custom_version))[:len(LOCKSTEP_MARKER)]
                found = int(msg.uid) == SIM_UID and custom == LOCKSTEP_MARKER
                break
        self._lockstep = found
        log.info("the vehicle %s a lock-step simulator (AUTOPILOT_VERSION)", "is" if found else "is not")
        return found

    def run_command(
        self,
        what: str,
        send: Callable[[int], None],
        ack_commands: set[int],
        done: Callable[[], bool],
        timeout_s: float,
        fallback: Callable[[], None] | None = None,
        resend_s: float = 0.5,
    ) -> None:
        """Send a command until ``done()`` (HEARTBEAT-confirmed), a refusal, or the deadline.

        The command is re-sent every ``resend_s`` (its ACK may be lost). An ACCEPTED ack pauses the re-sends
        for ``ack_hold_s``, asking for a HEARTBEAT instead (MAV_CMD_REQUEST_MESSAGE; the confirming one may be
        lost); if the HEARTBEAT still does not show the state after that, the ack was a late or duplicated one
        of an earlier request (acks carry no request id) and re-sending resumes. With a ``fallback``
        (SET_MODE for DO_SET_MODE) the two alternate, and after an UNSUPPORTED answer only the fallback is
        sent. A refusal is ignored when the HEARTBEAT already shows the wanted state; after a re-send it is
        believed only if the HEARTBEAT does not show the state within ``refusal_grace_s`` (a firmware may
        refuse a repeat of a command it already applied, e.g. ArduSub's disarm when disarmed).
        """
        refusal_grace_s = 1.5
        ack_hold_s = 1.0
        ack_hold_until = -math.inf
        if done():
            log.debug("%s: already so", what)
            return
        started = time.monotonic()
        deadline = started + timeout_s
        acked = False
        only_fallback = False
        attempt = 0
        refused: tuple[CommandRejectedError, float] | None = None
        vehicle = self._transport.identity

        def interesting(m: Any) -> bool:
            if m.get_type() == "HEARTBEAT":
                return True
            return int(m.command) in ack_commands

        def send_next() -> None:
            nonlocal attempt
            try:
                if fallback is not None and (only_fallback or attempt % 2 == 1):
                    fallback()
                else:
                    send(attempt)
            finally:
                attempt += 1

        with self._transport.subscribe({"COMMAND_ACK", "HEARTBEAT"}, interesting) as q:
            send_next()
            next_resend = started + resend_s
            while True:
                if done():
                    log.info("%s: confirmed by HEARTBEAT (%d request(s))", what, attempt)
                    return
                now = time.monotonic()
                if refused is not None and now >= refused[1]:
                    raise refused[0]
                if now >= deadline:
                    state = self._heartbeat.state()
                    seen = "no heartbeat" if state is None else f"armed={state[0]} mode={state[1]}"
                    raise LinkTimeoutError(
                        f"{what}: not confirmed by HEARTBEAT within {timeout_s:g} s on {self._transport.connection} "
                        f"after {attempt} request(s) ({'acknowledged' if acked else 'no COMMAND_ACK'}; "
                        f"vehicle shows {seen})"
                    )
                if now >= next_resend:
                    if now < ack_hold_until:
                        self.request_heartbeat()
                    else:
                        send_next()
                    next_resend = now + resend_s
                try:
                    msg = q.get(timeout=max(0.005, min(deadline, next_resend) - now))
                except queue.Empty:
                    continue
                if msg.get_type() != "COMMAND_ACK":
                    continue
                result = int(msg.result)
                if result == RESULT_ACCEPTED:
                    acked = True
                    ack_hold_until = time.monotonic() + ack_hold_s
                elif result == RESULT_IN_PROGRESS:
                    next_resend = max(next_resend, time.monotonic() + resend_s)
                elif result == RESULT_UNSUPPORTED and fallback is not None and not only_fallback:
                    log.info("%s: %s unsupported, using the fallback", what, command_name(int(msg.command)))
                    only_fallback = True
                    fallback()
                    next_resend = time.monotonic() + resend_s
                elif done():
                    continue
                else:
                    texts = self._transport.statustexts_since(started - 0.5)
                    why = f" (vehicle said: {' | '.join(texts)})" if texts else ""
                    error = CommandRejectedError(
                        f"{what}: vehicle {vehicle.system_id}/{vehicle.component_id} answered "
                        f"{command_name(int(msg.command))} with {result_name(result)}{why}"
                    )
                    if attempt <= 1:
                        raise error
                    if refused is None:
                        refused = (error, min(deadline, time.monotonic() + refusal_grace_s))

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> None:
        """MAV_CMD_DO_SET_MODE alternating with SET_MODE, confirmed by HEARTBEAT custom_mode."""
        sysid, _ = self._transport.target()
        mode = int(custom_mode)

        def send(attempt: int) -> None:
            self._transport.command_long(
                CMD_DO_SET_MODE, [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode], confirmation=min(attempt, 255)
            )

        def fallback() -> None:
            self._transport.send(lambda mav: mav.set_mode_send(sysid, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode))

        def done() -> bool:
            state = self._heartbeat.state()
            return state is not None and state[1] == mode

        self.run_command(
            f"set mode {mode_name(mode)}", send, {CMD_DO_SET_MODE, SET_MODE_ACK_COMMAND}, done, timeout_s, fallback
        )

    def _arm_disarm(self, arm: bool, timeout_s: float) -> None:
        def send(attempt: int) -> None:
            self._transport.command_long(CMD_ARM_DISARM, [1.0 if arm else 0.0], confirmation=min(attempt, 255))

        def done() -> bool:
            state = self._heartbeat.state()
            return state is not None and state[0] == arm

        self.run_command("arm" if arm else "disarm", send, {CMD_ARM_DISARM}, done, timeout_s)

    def arm(self, timeout_s: float = 5.0) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1), confirmed by the armed bit of HEARTBEAT."""
        self._arm_disarm(True, timeout_s)

    def disarm(self, timeout_s: float = 5.0) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(0), confirmed by the armed bit clearing."""
        self._arm_disarm(False, timeout_s)

    def command_until_ack(
        self, command: int, params: list[float], timeout_s: float, resend_s: float = 0.5
    ) -> int | None:
        """Send a COMMAND_LONG every ``resend_s`` until a final COMMAND_ACK or ``timeout_s``; returns the
        MAV_RESULT, or None if never answered. IN_PROGRESS extends the wait, resends stop."""
        deadline = time.monotonic() + timeout_s
        attempt = 0
        with self._transport.subscribe({"COMMAND_ACK"}, lambda m: int(m.command) == command) as q:
            next_send = time.monotonic()
            in_progress = False
            while True:
                now = time.monotonic()
                if now >= deadline:
                    return None
                if now >= next_send and not in_progress:
                    self._transport.command_long(command, params, confirmation=min(attempt, 255))
                    attempt += 1
                    next_send = now + resend_s
                msg = get_before(q, min(deadline, next_send) if not in_progress else deadline)
                if msg is None:
                    continue
                if int(msg.result) == RESULT_IN_PROGRESS:
                    in_progress = True
                    deadline = max(deadline, time.monotonic() + timeout_s)
                    continue
                return int(msg.result)

    def set_heading_target(self, heading_rad: float) -> None:
        """Heading target [rad] for the hold modes: SET_ATTITUDE_TARGET, yaw only, THROTTLE_IGNORE (no ACK)."""
        sysid, compid = self._transport.target()
        half = 0.5 * wrap_pi(heading_rad)
        q = [math.cos(half), 0.0, 0.0, math.sin(half)]
        mask = (
            mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
            | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        )
        t = self._boot_ms()
        self._transport.send(lambda mav: mav.set_attitude_target_send(t, sysid, compid, mask, q, 0.0, 0.0, 0.0, 0.5))

    def request_depth_frame(self, rate_hz: float = 10.0, timeout_s: float = 2.0) -> bool:
        """Start following the home-vs-EKF-origin depth offset (:mod:`selfosc_mav.link.depth_frame`).

        Asks for LOCAL_POSITION_NED at ``rate_hz`` with MAV_CMD_SET_MESSAGE_INTERVAL only, never
        REQUEST_DATA_STREAM (that would also change GLOBAL_POSITION_INT, the stream the depth is measured
        on). Returns whether the vehicle accepted; either way the messages that arrive are used. Idempotent.
        """
        if self._depth_frame is None:
            frame = DepthFrame()
            self._depth_queue = self._depth_subscription.enter_context(
                self._transport.subscribe({"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"})
            )
            self._depth_frame = frame
        result = self.command_until_ack(
            CMD_SET_MESSAGE_INTERVAL, [mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / rate_hz], timeout_s
        )
        if result != RESULT_ACCEPTED:
            how = "unanswered" if result is None else result_name(result)
            log.info("LOCAL_POSITION_NED at %g Hz: SET_MESSAGE_INTERVAL %s; depth targets stay home-relative "
                     "unless it arrives anyway", rate_hz, how)
            return False
        return True

    def _drain_depth_frame(self) -> None:
        q, frame = self._depth_queue, self._depth_frame
        if q is None or frame is None:
            return
        while True:
            try:
                frame.add(q.get_nowait())
            except queue.Empty:
                return

    def depth_offset_m(self) -> float | None:
        """relative_alt + LOCAL_POSITION_NED.z [m] now, or None (not requested, not sent, or stale)."""
        self._drain_depth_frame()
        return None if self._depth_frame is None else self._depth_frame.offset_m()

    def set_depth_target(self, depth_m: float) -> None:
        """Depth target [m below home, down positive] in ALT_HOLD: SET_POSITION_TARGET_GLOBAL_INT (no ACK).

        ``alt`` = −depth_m converted to the EKF-origin frame ArduSub's ALT_HOLD takes it in, when the offset
        is known (:meth:`request_depth_frame`); otherwise −depth_m as before.
        """
        sysid, compid = self._transport.target()
        offset = self.depth_offset_m()
        alt = origin_alt(-float(depth_m), offset)
        if offset is not None and (self._offset_logged is None or abs(offset - self._offset_logged) > 0.005):
            self._offset_logged = offset
            log.info("depth target in the EKF-origin frame: relative_alt + LOCAL_POSITION_NED.z = %+.3f m", offset)
        # everything ignored but the Z position (bit 4 = Z ignore cleared)
        mask = 0b0000_1101_1111_1011
        t = self._boot_ms()
        self._transport.send(
            lambda mav: mav.set_position_target_global_int_send(
                t,
                sysid,
                compid,
                mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mask,
                0,
                0,
                alt,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )
