"""Bad input never stops the simulator or changes its state unduly; each case is counted."""

from __future__ import annotations

import math
import random
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.testing import SimProcess
from tests.sim.conftest import Gcs


def test_survives_garbage_flood(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--speedup", "2")
    gcs = gcs_factory(sim.address)
    assert gcs.recv("HEARTBEAT", 3) is not None
    rng = random.Random(1)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    packer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    good = [
        mavlink.MAVLink_param_set_message(1, 1, b"IPD_YAW_KP", 0.9, 9).pack(packer),
        mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(packer),
        mavlink.MAVLink_rc_channels_override_message(1, 1, *([1900] * 8)).pack(packer),
    ]
    try:
        for i in range(3000):
            kind = i % 6
            if kind == 0:
                data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
            elif kind == 1:  # truncated packets
                pkt = rng.choice(good)
                data = pkt[: rng.randint(1, len(pkt) - 1)]
            elif kind == 2:  # corrupted CRC / payload
                pkt = bytearray(rng.choice(good))
                pkt[rng.randrange(10, len(pkt))] ^= 0xFF
                data = bytes(pkt)
            elif kind == 3:  # MAVLink start bytes followed by junk
                data = b"\xfd" + bytes(rng.getrandbits(8) for _ in range(40))
            elif kind == 4:  # well-formed, but from a non-GCS sysid
                data = mavlink.MAVLink_rc_channels_override_message(1, 1, *([1900] * 8)).pack(
                    mavlink.MAVLink(None, srcSystem=77, srcComponent=1))
            else:  # NaN and out-of-range values from the GCS
                data = mavlink.MAVLink_param_set_message(1, 1, b"IPD_Z_KI", math.nan, 9).pack(packer)
                data += mavlink.MAVLink_command_long_message(
                    1, 1, 176, 0, math.nan, math.inf, 0, 0, 0, 0, 0).pack(packer)
                data += mavlink.MAVLink_set_attitude_target_message(
                    0, 1, 1, 64, [math.nan, 0, 0, 0], 0, 0, 0, 0).pack(packer)
                data += mavlink.MAVLink_rc_channels_override_message(1, 1, *([40000] * 8)).pack(packer)
            raw.sendto(data, (sim.host, sim.port))
            if i % 200 == 199:
                time.sleep(0.005)  # a flood, but not one that only tests the kernel's socket buffer
    finally:
        raw.close()
    assert sim.proc is not None and sim.proc.poll() is None
    # still answers, and nothing bad got through
    hb = gcs.recv("HEARTBEAT", 3)
    assert hb is not None and not hb.base_mode & 128 and hb.custom_mode == 19
    gcs.drain(0.3)
    value = next(m.param_value for m in (gcs.read_param("IPD_Z_KI") for _ in range(3)) if m is not None)
    assert math.isclose(value, 0.05, rel_tol=1e-6)
    assert gcs.set_param("IPD_Z_KI", 0.07) is not None
    rc = gcs.recv("RC_CHANNELS", 3)
    assert rc.chan1_raw == 1500
    gcs.mav.command_long_send(1, 1, 512, 0, 1, 0, 0, 0, 0, 0, 0)
    status = gcs.recv("SYS_STATUS", 2)
    assert status.errors_comm > 100 and status.errors_count1 > 100 and status.errors_count2 > 100
