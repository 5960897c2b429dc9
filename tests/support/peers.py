"""A small scripted MAVLink vehicle for testing MavlinkLink, written with raw pymavlink.

It listens on ``udpin:127.0.0.1:0`` (or sends to a given port with ``udpout``), answers heartbeats, modes,
arming, message-interval requests and the parameter protocol the way ArduSub does (reference §1, §2, §5,
§6.1), and records everything it receives. Behaviour knobs are plain attributes a test sets before use.

RC overrides are applied to :attr:`ScriptedVehicle.rc` (65535 keeps, 0 releases to 1500 on channels 1-8) and,
with ``rc_echo``, answered by one RC_CHANNELS report each, stamped with a vehicle time newer than anything the
peer sent before (so a release can be confirmed). With ``signing_key`` the peer signs what it sends and, like
ArduPilot once a key is set, ignores unsigned or badly signed messages.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2


@dataclass
class Received:
    t: float
    msg: Any


@dataclass
class PeerParam:
    value: float
    ptype: int = mav2.MAV_PARAM_TYPE_REAL32


def _f32(x: float) -> float:
    import struct

    return float(struct.unpack("<f", struct.pack("<f", x))[0])


@dataclass
class ScriptedVehicle:
    system_id: int = 1
    component_id: int = 1
    connect_to_port: int | None = None
    heartbeat_period_s: float = 0.2
    mode: int = 19
    armed: bool = False
    params: dict[str, PeerParam] = field(default_factory=dict)
    # behaviour knobs
    send_heartbeats: bool = True
    arm_refusal: str | None = None
    refused_modes: set[int] = field(default_factory=set)
    answer_do_set_mode: bool = True
    answer_set_mode: bool = True
    interval_result: int | None = mav2.MAV_RESULT_ACCEPTED  # None = never answer
    drop_list_indices: set[int] = field(default_factory=set)  # dropped from the PARAM_REQUEST_LIST burst
    never_send_indices: set[int] = field(default_factory=set)  # never sent, not even by index
    echo_override: dict[str, float] = field(default_factory=dict)
    no_echo: set[str] = field(default_factory=set)
    param_error_for_unknown: bool = True
    # lock-step (start_lockstep): emit ATTITUDE frames, waiting for one override after each
    lockstep_frames: int = 0
    lockstep_fallback_s: float = 0.25
    rc_echo: bool = True  # answer every RC_CHANNELS_OVERRIDE with an RC_CHANNELS report
    latch_on_release: bool = False  # ArduSub without receiver: a released channel keeps its last value
    signing_key: bytes | None = None
    param_error_for_unknown_set: bool = False  # ArduPilot 4.7: PARAM_SET of an unknown name → PARAM_ERROR

    def __post_init__(self) -> None:
        if self.connect_to_port is None:
            self.conn = mavutil.mavlink_connection(
                "udpin:127.0.0.1:0", source_system=self.system_id, source_component=self.component_id
            )
        else:
            self.conn = mavutil.mavlink_connection(
                f"udpout:127.0.0.1:{self.connect_to_port}",
                source_system=self.system_id,
                source_component=self.component_id,
            )
        self.conn.mav = mav2.MAVLink(self.conn, srcSystem=self.system_id, srcComponent=self.component_id)
        self.conn.mav.robust_parsing = True
        self.conn.first_byte = False
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=None, link_id=7)
        self.rc: dict[int, int] = {ch: 1500 for ch in range(1, 9)}
        self._t0 = time.monotonic()
        self._max_stamp_ms = 0
        self.port: int = self.conn.port.getsockname()[1]
        self.received: list[Received] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.lockstep_fallbacks = 0
        self.lockstep_done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def start_lockstep(self, frames: int) -> None:
        """Emit ``frames`` ATTITUDE frames, each waiting for one RC_CHANNELS_OVERRIDE (or the fallback)."""
        self.lockstep_frames = frames
        threading.Thread(target=self._lockstep, daemon=True).start()

    # ------------------------------------------------------------------ plumbing
    def send(self, fn: str, *args: Any) -> None:
        with self.lock:
            getattr(self.conn.mav, fn)(*args)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()

    def of_type(self, mtype: str) -> list[Any]:
        return [r.msg for r in list(self.received) if r.msg.get_type() == mtype]

    def timed(self, mtype: str) -> list[Received]:
        return [r for r in list(self.received) if r.msg.get_type() == mtype]

    def wait_for(self, mtype: str, n: int = 1, timeout: float = 3.0) -> list[Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.of_type(mtype)
            if len(got) >= n:
                return got
            time.sleep(0.01)
        raise AssertionError(f"peer got {len(self.of_type(mtype))} {mtype}, wanted {n}")

    def heartbeat(self) -> None:
        base = 1 | 16 | 64 | (128 if self.armed else 0)
        self.send("heartbeat_send", mav2.MAV_TYPE_SUBMARINE, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, 4)

    def statustext(self, text: str, severity: int = 4) -> None:
        self.send("statustext_send", severity, text.encode())

    def _stamp(self, t_ms: int) -> int:
        self._max_stamp_ms = max(self._max_stamp_ms, t_ms)
        return t_ms

    def vehicle_ms(self) -> int:
        """A vehicle time newer than every stamp sent so far (monotonic ms since start, at least)."""
        now = int((time.monotonic() - self._t0) * 1000)
        return self._stamp(max(now, self._max_stamp_ms + 1))

    def attitude(self, t_ms: int, yaw: float, yawspeed: float) -> None:
        self.send("attitude_send", self._stamp(t_ms), 0.0, 0.0, yaw, 0.0, 0.0, yawspeed)

    def global_position(self, t_ms: int, relative_alt_mm: int, vz_cms: int) -> None:
        self.send(
            "global_position_int_send", self._stamp(t_ms), 0, 0, relative_alt_mm, relative_alt_mm, 0, 0, vz_cms, 0
        )

    def rc_channels(self) -> None:
        raw = [self.rc.get(ch, 0) for ch in range(1, 19)]
        self.send("rc_channels_send", self.vehicle_ms(), 8, *raw, 255)

    def _param_value(self, name: str, index: int) -> None:
        p = self.params[name]
        self.send("param_value_send", name.encode(), p.value, p.ptype, len(self.params), index)

    # ------------------------------------------------------------------ main loop
    def _run(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self.send_heartbeats and now >= next_hb:
                self.heartbeat()
                next_hb = now + self.heartbeat_period_s
            with self.lock:
                msg = self.conn.recv_msg()
            if msg is None:
                self.conn.select(0.01)
                continue
            if msg.get_type() == "BAD_DATA":
                continue
            if not self.received and self.send_heartbeats:
                self.heartbeat()  # answer a new GCS at once, as a udpin vehicle learns its address now
            self.received.append(Received(time.monotonic(), msg))
            self._handle(msg)

    def _ack(self, command: int, result: int) -> None:
        self.send("command_ack_send", command, result, 0, 0, 255, 0)

    def _handle(self, msg: Any) -> None:
        t = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.system_id):
            return  # like ArduSub: not for us
        if t == "RC_CHANNELS_OVERRIDE":
            for ch in range(1, 9):
                v = int(getattr(msg, f"chan{ch}_raw"))
                if v == 65535:
                    continue
                if v == 0:
                    if not self.latch_on_release:
                        self.rc[ch] = 1500
                    continue
                self.rc[ch] = v
            if self.rc_echo:
                self.rc_channels()
        elif t == "COMMAND_LONG":
            cmd = int(msg.command)
            if cmd == mav2.MAV_CMD_DO_SET_MODE:
                if not self.answer_do_set_mode:
                    return
                self._set_mode(int(msg.param2), cmd)
            elif cmd == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 == 1 and self.arm_refusal is not None:
                    self.statustext(self.arm_refusal)
                    self._ack(cmd, mav2.MAV_RESULT_FAILED)
                    return
                self.armed = msg.param1 == 1
                self._ack(cmd, mav2.MAV_RESULT_ACCEPTED)
                self.heartbeat()
            elif cmd == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
                if self.interval_result is not None:
                    self._ack(cmd, self.interval_result)
            else:
                self._ack(cmd, mav2.MAV_RESULT_UNSUPPORTED)
        elif t == "SET_MODE":
            if self.answer_set_mode:
                self._set_mode(int(msg.custom_mode), 11)
        elif t == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self.params):
                if i in self.drop_list_indices or i in self.never_send_indices:
                    continue
                self._param_value(name, i)
        elif t == "PARAM_REQUEST_READ":
            names = list(self.params)
            if msg.param_index >= 0:
                if msg.param_index < len(names) and msg.param_index not in self.never_send_indices:
                    self._param_value(names[msg.param_index], msg.param_index)
                return
            name = str(msg.param_id)
            if name in self.params:
                self._param_value(name, names.index(name))
            elif self.param_error_for_unknown:
                # ArduPilot 4.7: to the requester, MAV_PARAM_ERROR_DOES_NOT_EXIST (GCS_Param.cpp)
                self.send("param_error_send", msg.get_srcSystem(), msg.get_srcComponent(), name.encode(), -1, 1)
        elif t == "PARAM_SET":
            name = str(msg.param_id)
            if name not in self.params and self.param_error_for_unknown_set:
                self.send("param_error_send", msg.get_srcSystem(), msg.get_srcComponent(), name.encode(), -1, 1)
                return
            if name not in self.params or name in self.no_echo:
                return
            p = self.params[name]
            value = self.echo_override.get(name, float(msg.param_value))
            if p.ptype != mav2.MAV_PARAM_TYPE_REAL32:
                value = float(int(value))
            p.value = _f32(value)
            self.send("param_value_send", name.encode(), p.value, p.ptype, len(self.params), 65535)

    def _set_mode(self, mode: int, ack_cmd: int) -> None:
        if mode in self.refused_modes:
            self._ack(ack_cmd, mav2.MAV_RESULT_FAILED)
            return
        self.mode = mode
        self._ack(ack_cmd, mav2.MAV_RESULT_ACCEPTED)
        self.heartbeat()

    # ------------------------------------------------------------------ lock-step telemetry
    def _lockstep(self) -> None:
        t_ms = 1000
        for _k in range(self.lockstep_frames):
            if self._stop.is_set():
                return
            n_before = len(self.of_type("RC_CHANNELS_OVERRIDE"))
            t_emit = time.monotonic()
            self.attitude(t_ms, 0.001 * t_ms, 0.0)
            self._max_stamp_ms = max(self._max_stamp_ms, t_ms + 9)  # echoes in this frame stay inside it
            while len(self.of_type("RC_CHANNELS_OVERRIDE")) <= n_before:
                if time.monotonic() - t_emit > self.lockstep_fallback_s:
                    self.lockstep_fallbacks += 1
                    break
                time.sleep(0.0005)
            t_ms += 10
        self.lockstep_done.set()


def default_params() -> dict[str, PeerParam]:
    out = {f"TEST_P{i:02d}": PeerParam(0.1 * i) for i in range(30)}
    out["SYSID_MYGCS"] = PeerParam(255.0, mav2.MAV_PARAM_TYPE_INT16)
    out["FS_GCS_ENABLE"] = PeerParam(2.0, mav2.MAV_PARAM_TYPE_INT8)
    out["ATC_RAT_YAW_P"] = PeerParam(_f32(0.18))
    return out
