"""Release on SIGTERM and at interpreter exit, in a real child process talking to a scripted vehicle."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.support.peers import ScriptedVehicle

pytestmark = pytest.mark.timeout(30)

REPO = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import sys, time
    from selfosc_mav.link.mavlink import MavlinkLink
    from selfosc_mav.link.override import OverrideSession

    port, how = int(sys.argv[1]), sys.argv[2]
    link = MavlinkLink.connect(f"udpout:127.0.0.1:{port}", timeout_s=5.0, system_id=1)
    if how == "sigterm":
        with OverrideSession(link, [4]) as s:
            s.send({4: 1700})
            print("HOLDING", flush=True)
            time.sleep(20)
    else:  # "atexit": hold an override and just leave, without close()
        link.send_override({4: 1650})
        print("HOLDING", flush=True)
        time.sleep(0.2)
        sys.exit(0)
    """
)


def run_child(peer: ScriptedVehicle, how: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(peer.port), how],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip() == "HOLDING", (line, proc.stderr.read() if proc.poll() is not None and proc.stderr else "")
    return proc


def ch4(peer: ScriptedVehicle) -> list[int]:
    return [m.chan4_raw for m in peer.of_type("RC_CHANNELS_OVERRIDE") if m.chan4_raw != 65535]


def test_sigterm_releases_override() -> None:
    peer = ScriptedVehicle()
    try:
        proc = run_child(peer, "sigterm")
        try:
            peer.wait_for("RC_CHANNELS_OVERRIDE")
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode != 0
        deadline = time.monotonic() + 2.0
        while ch4(peer)[-2:] != [0, 0] and time.monotonic() < deadline:
            time.sleep(0.02)
        vals = ch4(peer)
        # neutral until the peer's RC_CHANNELS echo showed it, then 0 three times
        assert vals[0] == 1700 and 1500 in vals and vals[-3:] == [0, 0, 0], vals
        assert peer.rc[4] == 1500
    finally:
        peer.close()


def test_atexit_releases_override_left_held() -> None:
    peer = ScriptedVehicle()
    try:
        proc = run_child(peer, "atexit")
        proc.wait(timeout=10)
        assert proc.returncode == 0
        deadline = time.monotonic() + 2.0
        while ch4(peer)[-2:] != [0, 0] and time.monotonic() < deadline:
            time.sleep(0.02)
        vals = ch4(peer)
        assert vals[0] == 1650 and 1500 in vals and vals[-3:] == [0, 0, 0], vals
        assert peer.rc[4] == 1500
    finally:
        peer.close()
