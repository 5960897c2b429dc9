"""Commands: flight modes, arming, COMMAND_LONG / COMMAND_INT, SET_MODE and the attitude / position targets.

ArduSub's answers (§2 of the reference): a COMMAND_ACK for every command, STATUSTEXT for a refused mode, a
HEARTBEAT at once after a mode or arming change.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.endpoint.flight_control import FlightControl
from sim.endpoint.state import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    MODE_ALT_HOLD,
    MODE_STABILIZE,
    MODE_SURFACE,
    MODES,
    NEEDS_POSITION,
    SEV_INFO,
    SEV_WARNING,
    VehicleState,
)
from sim.endpoint.telemetry import MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION, Telemetry
from sim.physics import wrap_pi

log = logging.getLogger("sim.endpoint")


class Commands:
    """Mode, arming and setpoint handling; the message-rate commands go to :class:`Telemetry`."""

    def __init__(self, state: VehicleState, telemetry: Telemetry, flight: FlightControl) -> None:
        self.state = state
        self.telemetry = telemetry
        self.flight = flight

    def set_mode(self, mode: int) -> bool:
        """Sub::set_mode (§2.2): same mode succeeds silently; refusals are texted."""
        if mode == self.state.mode:
            return True
        name = MODES.get(mode)
        if name is None:
            self.state.statustext(SEV_WARNING, f"Mode change failed: no such mode {mode}")
            return False
        if mode in NEEDS_POSITION:
            self.state.statustext(SEV_WARNING, f"Mode change failed: {name} requires position")
            return False
        if mode == 21:
            self.state.statustext(SEV_WARNING, "Mode change failed: SURFTRAK requires rangefinder")
            return False
        self.state.mode = mode
        self.flight.restart_holds()
        log.info("mode %s", name)
        self.telemetry.send_heartbeat()
        return True

    def arm(self) -> bool:
        if self.state.armed:
            return True
        self.state.armed = True
        self.state.statustext(SEV_INFO, "Arming motors")
        self.telemetry.send_heartbeat()
        return True

    def disarm(self) -> bool:
        if not self.state.armed:
            return True
        self.state.armed = False
        self.flight.disengage()
        self.state.statustext(SEV_INFO, "Disarming motors")
        self.telemetry.send_heartbeat()
        return True

    def on_SET_MODE(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        if not msg.base_mode & 1:
            result = MAV_RESULT_UNSUPPORTED
        else:
            result = MAV_RESULT_ACCEPTED if self.set_mode(int(msg.custom_mode)) else MAV_RESULT_FAILED
        self.state.mav.command_ack_send(11, result, 0, 0, src, 0)

    def on_COMMAND_LONG(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg.command, params, src, msg.get_srcComponent())

    def on_COMMAND_INT(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        self._command(msg.command, params, src, msg.get_srcComponent())

    def _command(self, cmd: int, p: list[float], src: int, src_comp: int) -> None:
        after: int | None = None
        if any(isinstance(v, float) and math.isnan(v) for v in p[:2]) and cmd in (400, 176, 511, 512):
            self.state.stats.add("bad_values")
            result = MAV_RESULT_DENIED
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                result = MAV_RESULT_ACCEPTED if self.arm() else MAV_RESULT_FAILED
            elif p[0] == 0.0:
                result = MAV_RESULT_ACCEPTED if self.disarm() else MAV_RESULT_FAILED
            else:
                result = MAV_RESULT_UNSUPPORTED
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & 1:
                result = MAV_RESULT_UNSUPPORTED
            else:
                result = MAV_RESULT_ACCEPTED if self.set_mode(int(p[1])) else MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            result = MAV_RESULT_ACCEPTED if self.set_mode(MODE_SURFACE) else MAV_RESULT_FAILED
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.telemetry.set_message_interval(int(p[0]), p[1])
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self.telemetry.send_message_interval(int(p[0]))
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0])
            result = MAV_RESULT_ACCEPTED if self.telemetry.produces(msg_id) else MAV_RESULT_FAILED
            if result == MAV_RESULT_ACCEPTED:
                after = msg_id
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = MAV_RESULT_ACCEPTED, MSG_AUTOPILOT_VERSION
        elif cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            result, after = MAV_RESULT_ACCEPTED, MSG_HOME_POSITION
        else:
            self.state.stats.add("unsupported_commands")
            result = MAV_RESULT_UNSUPPORTED
        self.state.mav.command_ack_send(cmd, result, 0, 0, src, src_comp)
        if after is not None:
            self.telemetry.send_message(after)

    def on_SET_ATTITUDE_TARGET(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        if not msg.type_mask & 64 or msg.type_mask & 128:
            self.state.stats.add("ignored_setpoints")
            return
        w, x, y, z = msg.q
        if not all(math.isfinite(v) for v in (w, x, y, z)) or w * w + x * x + y * y + z * z < 1e-6:
            self.state.stats.add("bad_values")
            return
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        if self.state.mode in (MODE_STABILIZE, MODE_ALT_HOLD) and self.flight.yaw_hold.engaged:
            self.flight.yaw_hold.set_attitude_target(wrap_pi(yaw))
        else:
            self.state.stats.add("ignored_setpoints")

    def on_SET_POSITION_TARGET_GLOBAL_INT(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        if msg.type_mask & 4:
            self.state.stats.add("ignored_setpoints")
            return
        alt = float(msg.alt)
        if not math.isfinite(alt):
            self.state.stats.add("bad_values")
            return
        if self.state.mode == MODE_ALT_HOLD and self.flight.z_hold.engaged:
            # ArduSub's ALT_HOLD takes alt as up from the EKF origin, whatever the frame field says (ArduSub
            # GCS_Mavlink.cpp: pos_control.set_pos_desired_U_cm(packet.alt*100)); the hold runs below home
            depth = min(max(-alt + self.state.origin_offset_m, 0.0), self.state.profile.heave.floor_depth_m)
            self.flight.z_hold.set_target(-depth)
        else:
            self.state.stats.add("ignored_setpoints")
