"""The selfosc-sim command line: READY line, errors, --out, clean exit on signals."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.cli import main
from sim.testing import SimProcess

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "sim", *args], capture_output=True, text=True, timeout=timeout,
                          env=env, stdin=subprocess.DEVNULL)


def test_bad_profile_names_key_and_file(tmp_path: Path) -> None:
    bad = tmp_path / "mine.toml"
    bad.write_text((ROOT / "params" / "sim" / "videoray.toml").read_text().replace("[heave]", "[heave]\nmas_kg = 1"))
    res = _run("--profile", str(bad), "--listen", "127.0.0.1:0")
    assert res.returncode == 2
    assert "mine.toml" in res.stderr and "heave.mas_kg" in res.stderr
    assert main(["--profile", "no_such_profile"]) == 2


def test_ready_line_and_sigint_exit(start_sim: Callable[..., SimProcess]) -> None:
    sim = start_sim("--profile", "bluerov2_heavy")
    assert sim.host == "127.0.0.1" and sim.port > 0
    assert sim.proc is not None
    os.kill(sim.pid, signal.SIGINT)
    assert sim.proc.wait(5) == 0


def test_out_sends_to_a_listening_gcs(start_sim: Callable[..., SimProcess]) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(3.0)
    try:
        port = gcs.getsockname()[1]
        start_sim("--out", f"127.0.0.1:{port}", "--listen", "127.0.0.1:0")
        parser = mavlink.MAVLink(None)
        data, sim_addr = gcs.recvfrom(65535)
        # answer to where it came from, like MAVProxy's udpin does
        req = mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS", -1).pack(
            mavlink.MAVLink(None, srcSystem=255, srcComponent=190))
        gcs.sendto(req, sim_addr)
        deadline = time.monotonic() + 3
        found = None
        while time.monotonic() < deadline and found is None:
            data, _ = gcs.recvfrom(65535)
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "PARAM_VALUE" and m.param_id == "SYSID_MYGCS":
                    found = m
        assert found is not None and found.param_value == 255
    finally:
        gcs.close()


def test_dump_defaults_matches_file() -> None:
    res = _run("--dump-defaults")
    assert res.returncode == 0
    assert res.stdout == (ROOT / "params" / "sim-defaults.parm").read_text()
