"""The endpoint in-process (no socket traffic): its roles are wired and every handled message type has one role."""

from __future__ import annotations

import pytest

from sim.endpoint import SimOptions, VehicleEndpoint
from sim.endpoint.dispatch import message_handlers
from sim.params import ParamStore, param_table
from sim.profile import load_profile

HANDLED = {
    "HEARTBEAT", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "SET_MODE", "COMMAND_LONG", "COMMAND_INT",
    "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_GLOBAL_INT", "REQUEST_DATA_STREAM", "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ", "PARAM_SET", "FILE_TRANSFER_PROTOCOL",
}


class _Socket:
    """Records what the endpoint sends; receives nothing."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []

    def setblocking(self, flag: bool) -> None:
        pass

    def sendto(self, buf: bytes, addr: tuple[str, int]) -> int:
        self.sent.append((buf, addr))
        return len(buf)


def _endpoint(sock: _Socket, out: tuple[str, int] | None = None) -> VehicleEndpoint:
    profile = load_profile("falcon")
    params = ParamStore(profile.param_defaults, None, param_table())
    return VehicleEndpoint(profile, params, SimOptions(), sock, out_addr=out)  # type: ignore[arg-type]


def test_each_message_type_is_handled_by_one_role() -> None:
    ep = _endpoint(_Socket())
    handlers = message_handlers(ep.telemetry, ep.commands, ep.failsafe, ep.rc_input, ep.param_server)
    assert set(handlers) == HANDLED


def test_two_roles_handling_one_type_is_an_error() -> None:
    ep = _endpoint(_Socket())
    with pytest.raises(ValueError, match="two roles handle"):
        message_handlers(ep.param_server, ep.param_server)


def test_steps_stream_to_the_out_address_in_vehicle_time() -> None:
    sock = _Socket()
    ep = _endpoint(sock, out=("127.0.0.1", 9))
    frames = sum(ep.step() for _ in range(400))  # 1 s of vehicle time at 400 Hz
    assert ep.state.t_us == 1_000_000
    assert frames == ep.telemetry.frames > 0
    assert sock.sent and {addr for _, addr in sock.sent} == {("127.0.0.1", 9)}
