"""Telemetry (§5 of the reference): the schedule (SR0_* rates, SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) and
the messages themselves.

Every periodic message carrying vehicle time is sent in a *frame* at the fastest of their rates, right after the
physics step that makes it due (contracts.md, "Lock-step": a frame is what the lock-step GCS answers).
"""

from __future__ import annotations

import math
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.endpoint.rc_channels import RcChannels
from sim.endpoint.state import (
    GUIDED_FLAG_MODES,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    VehicleState,
)

HOME_LAT_E7 = 338103130  # ArduPilot autotest start location
HOME_LON_E7 = -1183938670
WATER_RHO_G = 1024.0 * 9.80665  # Pa per metre (SITL SimpleUnderWaterAtmosphere)

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_SYSTEM_TIME = 2
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_SERVO_OUTPUT_RAW = 36
MSG_RC_CHANNELS = 65
MSG_VFR_HUD = 74
MSG_SCALED_PRESSURE = 29
MSG_SCALED_PRESSURE2 = 137
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242

#: Periodic messages, their stream group (SR0_<group>, §5.3) and whether they carry vehicle time.
STREAMED: dict[int, tuple[str, bool]] = {
    MSG_SYS_STATUS: ("EXT_STAT", False),
    MSG_SYSTEM_TIME: ("EXTRA3", True),
    MSG_ATTITUDE: ("EXTRA1", True),
    MSG_VFR_HUD: ("EXTRA2", False),
    MSG_GLOBAL_POSITION_INT: ("POSITION", True),
    MSG_SCALED_PRESSURE: ("RAW_SENS", True),
    MSG_SCALED_PRESSURE2: ("RAW_SENS", True),
    MSG_RC_CHANNELS: ("RC_CHAN", True),
    MSG_SERVO_OUTPUT_RAW: ("RC_CHAN", True),
}
#: Only a stock ArduSub's EKF frames (``--autopilot ardusub``): ArduSub streams LOCAL_POSITION_NED in the
#: POSITION group with GLOBAL_POSITION_INT (GCS_Mavlink.cpp STREAM_POSITION_msgs: MSG_LOCATION,
#: MSG_LOCAL_POSITION) and sends GPS_GLOBAL_ORIGIN on request. The native I-PD mode sends neither, as before.
STREAMED_ARDUSUB: dict[int, tuple[str, bool]] = {MSG_LOCAL_POSITION_NED: ("POSITION", True)}
ON_REQUEST = {MSG_HEARTBEAT, MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION} | set(STREAMED)
ON_REQUEST_ARDUSUB = {MSG_GPS_GLOBAL_ORIGIN} | set(STREAMED_ARDUSUB)
#: REQUEST_DATA_STREAM ids → stream groups (MAV_DATA_STREAM_*).
DATA_STREAMS: dict[int, tuple[str, ...]] = {
    1: ("RAW_SENS",), 2: ("EXT_STAT",), 3: ("RC_CHAN",), 4: ("RAW_CTRL",), 6: ("POSITION",),
    10: ("EXTRA1",), 11: ("EXTRA2",), 12: ("EXTRA3",),
}  # fmt: skip
DATA_STREAMS[0] = tuple(g for gs in DATA_STREAMS.values() for g in gs)

# Vectored frame factors (§4.2): motor → (yaw, throttle, forward, lateral); roll/pitch not simulated.
VECTORED = ((1, 0, -1, 1), (-1, 0, -1, -1), (-1, 0, 1, 1), (1, 0, 1, -1), (0, -1, 0, 0), (0, -1, 0, 0))

#: AUTOPILOT_VERSION.uid of this simulator, and its flight_custom_version under --lockstep (contracts.md).
SIM_UID = 0x5E1F05C
LOCKSTEP_MARKER = b"lockstep"

FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # "4.5.7 official"
FLIGHT_SW_VERSION_47 = (4 << 24) | (7 << 16) | (0 << 8) | 0  # "4.7.0-dev"


class Telemetry:
    """What the vehicle streams and sends on request, at which interval, and when it is due."""

    def __init__(self, state: VehicleState, rc: RcChannels) -> None:
        self.state = state
        self.rc = rc
        self.explicit_interval_us: dict[int, int] = {}
        self.interval_us: dict[int, int] = {}
        self.next_due_us: dict[int, int] = {}
        self.frame_interval_us = 0
        self.next_frame_us = 0
        self.next_heartbeat_us = 0
        self.last_heartbeat_wall = 0.0
        self.frames = 0
        ardusub = state.opt.autopilot == "ardusub"
        self.streamed = {**STREAMED, **STREAMED_ARDUSUB} if ardusub else dict(STREAMED)
        self.requestable = ON_REQUEST | ON_REQUEST_ARDUSUB if ardusub else set(ON_REQUEST)
        self.recompute_intervals()

    def produces(self, msg_id: int) -> bool:
        """Whether this vehicle sends ``msg_id`` on request (MAV_CMD_REQUEST_MESSAGE)."""
        return msg_id in self.requestable

    def recompute_intervals(self) -> None:
        p = self.state.params
        old_frame = self.frame_interval_us
        for msg_id, (group, _) in self.streamed.items():
            if msg_id in self.explicit_interval_us:
                iv = self.explicit_interval_us[msg_id]
            else:
                rate = p[f"SR0_{group}"]
                iv = round(1e6 / rate) if rate > 0 else 0
            if iv > 0:
                iv = max(iv, self.state.dt_us)
            if iv != self.interval_us.get(msg_id):
                self.interval_us[msg_id] = iv
                self.next_due_us[msg_id] = self.state.t_us + iv if iv > 0 else 0
        self._update_plain_due()
        stamped = [iv for m, iv in self.interval_us.items() if iv > 0 and self.streamed[m][1]]
        self.frame_interval_us = min(stamped) if stamped else 0
        if self.frame_interval_us != old_frame:
            self.next_frame_us = self.state.t_us + self.frame_interval_us
            for m, iv in self.interval_us.items():
                if iv > 0 and self.streamed[m][1] and iv == self.frame_interval_us:
                    self.next_due_us[m] = self.next_frame_us

    def _update_plain_due(self) -> None:
        dues = [self.next_due_us[m] for m, iv in self.interval_us.items() if iv > 0 and not self.streamed[m][1]]
        self._next_plain_due = min(dues) if dues else 1 << 62

    def _advance_due(self, msg_id: int, iv: int) -> None:
        nxt = self.next_due_us[msg_id] + iv
        if nxt <= self.state.t_us:
            nxt = self.state.t_us + iv
        self.next_due_us[msg_id] = nxt

    def emit_due(self) -> bool:
        """After a physics step: the 1 Hz heartbeat and every message now due; True if a frame was emitted."""
        half = self.state.dt_us // 2
        if self.state.t_us + half >= self.next_heartbeat_us:
            self.next_heartbeat_us += 1_000_000
            self.send_heartbeat()
        frame = False
        self.state.meas_cache = None
        if self.state.t_us + half >= self._next_plain_due:
            for msg_id, iv in self.interval_us.items():
                if iv <= 0 or self.streamed[msg_id][1]:
                    continue
                if self.state.t_us + half >= self.next_due_us[msg_id]:
                    self._advance_due(msg_id, iv)
                    self.send_message(msg_id)
            self._update_plain_due()
        if self.frame_interval_us > 0 and self.state.t_us + half >= self.next_frame_us:
            frame = True
            self.frames += 1
            self.next_frame_us += self.frame_interval_us
            if self.next_frame_us <= self.state.t_us:
                self.next_frame_us = self.state.t_us + self.frame_interval_us
            for msg_id, iv in self.interval_us.items():
                if iv > 0 and self.streamed[msg_id][1] and self.state.t_us + half >= self.next_due_us[msg_id]:
                    self._advance_due(msg_id, iv)
                    self.send_message(msg_id)
        return frame

    def heartbeat_msg(self) -> Any:
        base = 1 | 16 | 64
        if self.state.mode in GUIDED_FLAG_MODES:
            base |= 8
        if self.state.armed:
            base |= 128
        status = 5 if self.state.failsafe else (4 if self.state.armed else 3)
        return self.state.mav.heartbeat_encode(
            mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.state.mode, status
        )

    def send_heartbeat(self) -> None:
        self.state.mav.send(self.heartbeat_msg())
        self.last_heartbeat_wall = time.monotonic()

    def send_message(self, msg_id: int) -> bool:
        """Send one message now (vehicle time stamps); False if this vehicle does not produce it."""
        state, mav = self.state, self.state.mav
        if msg_id == MSG_ATTITUDE:
            m = state.meas
            mav.attitude_send(state.time_boot_ms, 0.0, 0.0, m.heading_rad, 0.0, 0.0, m.yaw_rate_rad_s)
        elif msg_id == MSG_GLOBAL_POSITION_INT:
            m = state.meas
            alt_mm = round(-m.depth_m * 1000.0)
            hdg = round(math.degrees(m.heading_rad) * 100.0) % 36000
            mav.global_position_int_send(
                state.time_boot_ms, HOME_LAT_E7, HOME_LON_E7, alt_mm, alt_mm, 0, 0, round(-m.climb_m_s * 100.0), hdg
            )
        elif msg_id == MSG_LOCAL_POSITION_NED and msg_id in self.streamed:
            m = state.meas
            # z is down from the EKF origin, which lies origin_offset_m below home: relative_alt + z = −offset
            z = m.depth_m - state.origin_offset_m
            mav.local_position_ned_send(state.time_boot_ms, 0.0, 0.0, z, 0.0, 0.0, -m.climb_m_s)
        elif msg_id == MSG_GPS_GLOBAL_ORIGIN and msg_id in self.requestable:
            mav.gps_global_origin_send(HOME_LAT_E7, HOME_LON_E7, round(-state.origin_offset_m * 1000.0), state.t_us)
        elif msg_id == MSG_VFR_HUD:
            m = state.meas
            heading = round(math.degrees(m.heading_rad)) % 360
            throttle = round((state.u_heave + 1.0) * 50.0)
            mav.vfr_hud_send(0.0, 0.0, heading, throttle, -m.depth_m, m.climb_m_s)
        elif msg_id in (MSG_SCALED_PRESSURE, MSG_SCALED_PRESSURE2):
            depth = max(state.meas.depth_m, 0.0)
            press_hpa = (101325.0 + WATER_RHO_G * depth) / 100.0
            send = mav.scaled_pressure_send if msg_id == MSG_SCALED_PRESSURE else mav.scaled_pressure2_send
            send(state.time_boot_ms, press_hpa, 0.0, 1500)
        elif msg_id == MSG_RC_CHANNELS:
            raw = [self.rc.value(ch) for ch in range(1, 19)]
            mav.rc_channels_send(state.time_boot_ms, 16, *raw, 255)
        elif msg_id == MSG_SERVO_OUTPUT_RAW:
            mav.servo_output_raw_send(state.t_us & 0xFFFFFFFF, 0, *self._servo_pwms())
        elif msg_id == MSG_SYS_STATUS:
            sensors = 0x01 | 0x02 | 0x04 | 0x08 | 0x8000  # gyro, accel, mag, abs pressure, motor outputs
            errors = state.stats.counts
            health = sensors | mavlink.MAV_SYS_STATUS_GEOFENCE  # ArduPilot: fence "healthy" (not breached)
            bad = errors["bad_data"] + errors["parse_errors"] + errors["signing_rejected"]
            mav.sys_status_send(
                sensors,
                sensors,
                health,
                100,
                16000,
                -1,
                -1,
                0,
                min(65535, bad),
                min(65535, errors["wrong_sysid"]),
                min(65535, errors["bad_values"]),
                min(65535, errors["lockstep_fallbacks"]),
                min(65535, errors["overruns"]),
            )
        elif msg_id == MSG_SYSTEM_TIME:
            mav.system_time_send(state.boot_unix_us + state.t_us, state.time_boot_ms)
        elif msg_id == MSG_HEARTBEAT:
            self.send_heartbeat()
        elif msg_id == MSG_AUTOPILOT_VERSION:
            caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            )
            version = FLIGHT_SW_VERSION_47 if state.opt.firmware == "4.7" else FLIGHT_SW_VERSION
            # uid 0x5E1F05C says "selfosc-sim"; flight_custom_version "lockstep" says vehicle time waits for the
            # GCS's overrides (contracts.md, "Lock-step"), so the companion holds one where it would not on a
            # vehicle (the verification step's neutral: selfosc_mav/verify.py)
            custom = list(LOCKSTEP_MARKER) if state.opt.lockstep else [0] * 8
            mav.autopilot_version_send(caps, version, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0, SIM_UID)
        elif msg_id == MSG_HOME_POSITION:
            # x, y, z: home in the local (origin) frame, NED: home is origin_offset_m above the origin
            mav.home_position_send(
                HOME_LAT_E7, HOME_LON_E7, 0, 0.0, 0.0, -state.origin_offset_m, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                state.t_us
            )
        else:
            return False
        return True

    def _servo_pwms(self) -> list[int]:
        if not self.state.armed:
            return [1500] * 6 + [0, 0]
        fwd = self.rc.norm(self.rc.rcmap["FORWARD"])
        lat = self.rc.norm(self.rc.rcmap["LATERAL"])
        out = []
        for yf, tf, ff, lf in VECTORED:
            thrust = max(-1.0, min(1.0, yf * self.state.u_yaw + tf * self.state.u_heave + ff * fwd + lf * lat))
            out.append(round(1500 + 400 * thrust))
        return [*out, 0, 0]

    def send_message_interval(self, msg_id: int) -> int:
        """MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL (−1 = off) for a streamed message, else FAILED."""
        if msg_id in self.streamed:
            iv = self.interval_us[msg_id]
            self.state.mav.message_interval_send(msg_id, iv if iv > 0 else -1)
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_FAILED

    def set_message_interval(self, msg_id: int, interval: float) -> int:
        if msg_id not in self.streamed:
            return MAV_RESULT_FAILED
        if interval == 0.0:
            self.explicit_interval_us.pop(msg_id, None)
        elif interval < 0.0:
            self.explicit_interval_us[msg_id] = 0
        elif not math.isfinite(interval):
            self.state.stats.add("bad_values")
            return MAV_RESULT_DENIED
        else:
            self.explicit_interval_us[msg_id] = max(int(interval), self.state.dt_us)
        self.recompute_intervals()
        return MAV_RESULT_ACCEPTED

    def on_REQUEST_DATA_STREAM(self, msg: Any, src: int) -> None:
        if not self.state.for_us(msg):
            return
        groups = DATA_STREAMS.get(msg.req_stream_id)
        if groups is None:
            self.state.stats.add("bad_values")
            return
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for g in groups:
            self.state.params.set(f"SR0_{g}", rate, persist=False)
        # ArduPilot (GCS_Common.cpp handle_request_data_stream -> initialise_message_intervals_for_stream) sets
        # every message of the group to the stream's rate, undoing a SET_MESSAGE_INTERVAL: how a router's
        # periodic REQUEST_DATA_STREAM (MAVProxy --streamrate 4) cuts a companion's 100 Hz to 4 Hz
        for msg_id, (group, _) in self.streamed.items():
            if group in groups:
                self.explicit_interval_us.pop(msg_id, None)
        self.recompute_intervals()
