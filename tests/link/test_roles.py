"""The link's role protocols: MavlinkLink has every role, and the helpers need only the role they name."""

from __future__ import annotations

from collections.abc import Iterable

import pytest

from selfosc_mav.errors import ParameterTimeoutError
from selfosc_mav.link.base import (
    OverrideChannel,
    ParameterAccess,
    TelemetrySource,
    VehicleCommands,
    VehicleLink,
    VehicleStatusSource,
)
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.link.params import ParamReads, param_presence, read_param_any
from tests.support.peers import ScriptedVehicle

pytestmark = pytest.mark.timeout(20)


def test_mavlink_link_has_every_role() -> None:
    peer = ScriptedVehicle()
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{peer.port}", timeout_s=5.0, system_id=1)
    try:
        for role in (VehicleStatusSource, VehicleCommands, TelemetrySource, OverrideChannel, ParameterAccess):
            assert isinstance(link, role), role.__name__
        assert isinstance(link, VehicleLink)
        # the roles share the one connection instead of copying its state
        assert link.rc._transport is link.transport
        assert link.parameters._transport is link.transport
    finally:
        link.close()
        peer.close()
    assert link.transport.closed


class OnlyParameters:
    """A ParameterAccess and nothing else: a vehicle with MAV_GCS_SYSID whose read of SYSID_MYGCS is never
    answered, and whose full parameter list lacks it."""

    def __init__(self) -> None:
        self.params = {"MAV_GCS_SYSID": 255.0, "ATC_RAT_YAW_P": 0.18}
        self.batches: list[list[str]] = []

    def read_param(self, name: str, timeout_s: float = 5.0) -> float:
        if name not in self.params:
            raise ParameterTimeoutError(f"reading {name}: no answer")
        return self.params[name]

    def read_params(self, names: Iterable[str], timeout_s: float = 5.0) -> ParamReads:
        wanted = list(names)
        self.batches.append(wanted)
        return ParamReads(
            values={n: self.params[n] for n in wanted if n in self.params},
            unanswered=[n for n in wanted if n not in self.params],
            requests=len(wanted),
        )

    def read_all_params(self, timeout_s: float = 60.0) -> dict[str, float]:
        return dict(self.params)

    def write_param(self, name: str, value: float, retries: int = 7, timeout_s: float = 1.0) -> float:
        self.params[name] = value
        return value


def test_param_helpers_need_only_parameter_access() -> None:
    link = OnlyParameters()
    assert isinstance(link, ParameterAccess)
    assert not isinstance(link, VehicleLink)
    assert param_presence(link, ["SYSID_MYGCS", "MAV_GCS_SYSID"], timeout_s=5.0) == {
        "SYSID_MYGCS": False,
        "MAV_GCS_SYSID": True,
    }
    assert link.batches[0] == ["SYSID_MYGCS", "MAV_GCS_SYSID"]  # read by name all at once
    assert read_param_any(link, ["SYSID_MYGCS", "MAV_GCS_SYSID"], timeout_s=5.0) == ("MAV_GCS_SYSID", 255.0)
