"""Parameter protocol (reference §6.1) with raw pymavlink against a running sim."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

from sim.params import read_parm_file
from sim.testing import SimProcess
from tests.sim.conftest import Gcs

ROOT = Path(__file__).resolve().parents[2]


def _read_all(gcs: Gcs, timeout: float = 10.0) -> dict[int, object]:
    gcs.mav.param_request_list_send(1, 1)
    got: dict[int, object] = {}
    deadline = time.monotonic() + timeout
    count = None
    while time.monotonic() < deadline and (count is None or len(got) < count):
        m = gcs.recv("PARAM_VALUE", 1.0)
        if m is None:
            continue
        count = m.param_count
        got[m.param_index] = m
    return got


def test_full_list_is_consistent(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    got = _read_all(gcs)
    counts = {m.param_count for m in got.values()}  # type: ignore[attr-defined]
    assert len(counts) == 1
    (count,) = counts
    assert sorted(got) == list(range(count))
    names = [m.param_id for m in got.values()]  # type: ignore[attr-defined]
    assert len(set(names)) == count
    for needed in ("SYSID_MYGCS", "RC_OVERRIDE_TIME", "FS_GCS_ENABLE", "ATC_RAT_YAW_P", "PSC_ACCZ_P",
                   "IPD_ENABLE", "IPD_YAW_KI", "IPD_YAW_RLIM", "IPD_Z_FF", "SR0_EXTRA1"):
        assert needed in names
    # served defaults are the documented defaults file
    defaults = read_parm_file(ROOT / "params" / "sim-defaults.parm")
    served = {m.param_id: m.param_value for m in got.values()}  # type: ignore[attr-defined]
    assert served.keys() == defaults.keys()
    for name, value in defaults.items():
        assert math.isclose(served[name], value, rel_tol=1e-6), name
    types = {m.param_id: m.param_type for m in got.values()}  # type: ignore[attr-defined]
    assert types["SYSID_MYGCS"] == 4 and types["FS_GCS_ENABLE"] == 2 and types["IPD_YAW_KP"] == 9


def test_read_by_name_and_index(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    by_name = gcs.read_param("RC_OVERRIDE_TIME")
    assert by_name is not None and by_name.param_value == 3.0
    gcs.mav.param_request_read_send(1, 1, b"", by_name.param_index)
    by_index = gcs.recv("PARAM_VALUE", 3, lambda m: m.param_index == by_name.param_index)
    assert by_index is not None and by_index.param_id == "RC_OVERRIDE_TIME"


def test_set_read_back_and_coercion(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    echo = gcs.set_param("IPD_YAW_KP", 0.75)
    assert echo is not None and echo.param_index == 65535 and math.isclose(echo.param_value, 0.75)
    assert math.isclose(gcs.read_param("IPD_YAW_KP").param_value, 0.75)
    # integer parameter: C-style cast of the float
    echo = gcs.set_param("FS_GCS_ENABLE", 1.9, ptype=2)
    assert echo.param_value == 1.0 and echo.param_type == 2
    # out of range: clamped, and the echo carries what was stored
    echo = gcs.set_param("IPD_YAW_RLIM", -5.0)
    assert echo.param_value == 0.0


def test_unknown_name_and_nan_are_ignored(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    _, gcs = sim_gcs
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)
    assert gcs.recv("PARAM_VALUE", 0.5, lambda m: m.param_id == "NO_SUCH_PARAM") is None
    gcs.mav.param_set_send(1, 1, b"IPD_Z_KP", float("nan"), 9)
    assert gcs.recv("PARAM_VALUE", 0.5, lambda m: m.param_id == "IPD_Z_KP") is None
    assert math.isclose(gcs.read_param("IPD_Z_KP").param_value, 0.4, rel_tol=1e-6)  # unchanged
    gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    assert gcs.recv("PARAM_VALUE", 0.5) is None  # ArduSub <= 4.6: no reply; and it still answers:
    assert gcs.read_param("SYSID_MYGCS").param_value == 255


def test_persistence_across_restart(tmp_path: Path, start_sim: Callable[..., SimProcess],
                                    gcs_factory: Callable[..., Gcs]) -> None:
    pfile = tmp_path / "vehicle.parm"
    sim = start_sim("--params-file", str(pfile))
    gcs = gcs_factory(sim.address)
    assert gcs.set_param("IPD_YAW_KI", 0.125).param_value == 0.125
    assert gcs.set_param("RC_OVERRIDE_TIME", 1.5).param_value == 1.5
    sim.stop()
    assert "IPD_YAW_KI 0.125" in pfile.read_text()
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temp file
    sim2 = start_sim("--params-file", str(pfile))
    gcs2 = gcs_factory(sim2.address)
    assert gcs2.read_param("IPD_YAW_KI").param_value == 0.125
    assert gcs2.read_param("RC_OVERRIDE_TIME").param_value == 1.5
    assert math.isclose(gcs2.read_param("IPD_YAW_KP").param_value, 0.3, rel_tol=1e-6)  # never set


def test_defaults_file_is_generated_from_the_table() -> None:
    from sim.params import defaults_parm_text

    assert (ROOT / "params" / "sim-defaults.parm").read_text() == defaults_parm_text()


def test_mavlink_ftp_is_nakked_so_gcs_falls_back(sim_gcs: tuple[SimProcess, Gcs]) -> None:
    # MAVProxy first tries @PARAM/param.pck over MAVLink FTP; a quick NAK makes it use PARAM_REQUEST_LIST.
    _, gcs = sim_gcs
    payload = [0] * 251
    payload[0], payload[2], payload[3] = 7, 1, 4  # seq 7, session 1, OpenFileRO
    gcs.mav.file_transfer_protocol_send(0, 1, 1, payload)
    nak = gcs.recv("FILE_TRANSFER_PROTOCOL", 2)
    assert nak is not None and nak.target_system == 255
    assert (nak.payload[0], nak.payload[3], nak.payload[5], nak.payload[12]) == (8, 129, 4, 10)
