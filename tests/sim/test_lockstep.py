"""Lock-step frame rule of docs/contracts.md: frames wait for the GCS's override; determinism; throughput."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from pathlib import Path

from sim.testing import SimProcess
from tests.sim.conftest import Gcs

ATTITUDE = 30
ROOT = Path(__file__).resolve().parents[2]


def _noisy_profile(tmp_path: Path) -> Path:
    src = (ROOT / "params" / "sim" / "falcon.toml").read_text()
    path = tmp_path / "falcon_noisy.toml"
    path.write_text(src.replace("bias_N = 10.0", "bias_N = 0.0")
                    + "\n[sensors]\nheading_noise_deg = 0.5\nlatency_s = 0.02\n")
    return path


def _relay_trace(sim: SimProcess, gcs: Gcs, frames: int) -> list[tuple[int, float, float]]:
    """Arm, 200 Hz ATTITUDE, then a relay (x_a 10°, u ±0.5) answering every sample with one override."""
    assert gcs.set_rate(ATTITUDE, 200).result == 0
    assert gcs.command(400, 1).result == 0
    gcs.drain()
    gcs.override(ch4=1500)
    trace: list[tuple[int, float, float]] = []
    out = 1700
    ref = math.radians(30)
    while len(trace) < frames:
        m = gcs.recv("ATTITUDE", 2.0)
        assert m is not None, "no frame"
        trace.append((m.time_boot_ms, m.yaw, m.yawspeed))
        e = ref - m.yaw
        if e > math.radians(10):
            out = 1700
        elif e < -math.radians(10):
            out = 1300
        gcs.override(ch4=out)
    return trace


def test_same_seed_same_replies_identical_trace(tmp_path: Path, start_sim: Callable[..., SimProcess],
                                                gcs_factory: Callable[..., Gcs]) -> None:
    profile = str(_noisy_profile(tmp_path))
    traces = []
    for seed in ("3", "3", "4"):
        sim = start_sim("--profile", profile, "--lockstep", "--start-paused", "--seed", seed,
                        "--lockstep-fallback", "2")
        gcs = gcs_factory(sim.address)
        traces.append(_relay_trace(sim, gcs, 600))
        sim.stop()
    assert traces[0] == traces[1]
    assert traces[0] != traces[2]
    stamps = [t for t, _, _ in traces[0]]
    assert all(b - a == 5 for a, b in itertools.pairwise(stamps))  # one frame every 5 ms
    assert max(abs(y) for _, y, _ in traces[0]) > math.radians(35)  # it really oscillated


def test_frames_wait_for_the_reply(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    sim = start_sim("--lockstep", "--lockstep-fallback", "0.6")
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(ATTITUDE, 200).result == 0
    gcs.override(ch4=1500)
    # answer 200 frames as fast as possible and measure throughput
    n = 0
    t0 = time.monotonic()
    first = last = None
    while n < 2000:
        m = gcs.recv("ATTITUDE", 1.0)
        assert m is not None
        first = first if first is not None else m.time_boot_ms
        last = m.time_boot_ms
        gcs.override(ch4=1500)
        n += 1
    wall = time.monotonic() - t0
    fps = n / wall
    print(f"lock-step throughput: {fps:.0f} frames/s ({(last - first) / 1000 / wall:.1f}x real time at 200 Hz)")
    assert fps > 400  # faster than real time at 200 Hz frames even on a loaded 2-core machine
    # stop answering: at most one more frame until the fallback (0.6 s) lets it advance
    gcs.drain(0.3)
    stalled = []
    end = time.monotonic() + 0.25
    while time.monotonic() < end:
        m = gcs.conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.05)
        if m is not None:
            stalled.append(m)
    assert len(stalled) <= 1
    # after the fallback it advances by itself (one frame per fallback period), and says so once
    txt = gcs.recv("STATUSTEXT", 2.0, lambda m: "Lockstep" in m.text)
    assert txt is not None
    gcs.override(ch4=0)  # release: free-running again, paced by the wall clock
    gcs.drain(0.2)
    a = gcs.recv("ATTITUDE", 1.0)
    time.sleep(0.5)
    gcs.drain()
    b = gcs.recv("ATTITUDE", 1.0)
    assert 300 < b.time_boot_ms - a.time_boot_ms < 900


def test_lockstep_waits_from_the_first_override_under_an_uplink_delay(
        start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    """contracts.md: lock-step runs while an override was *received* within RC_OVERRIDE_TIME. Under
    --command-latency-s it is applied 0.1 s later; vehicle time must not run free in between (at --speedup 20
    those 20 frames came in 5 ms of wall time and became a backlog the GCS answered late: the override echo
    then read the uplink 5-90 ms long, test_tune_udp's echo test). --start-paused: vehicle time stands still
    until the override arrives, so what follows it is counted exactly, however loaded the host."""
    sim = start_sim("--lockstep", "--start-paused", "--command-latency-s", "0.1", "--lockstep-fallback", "2",
                    "--speedup", "20")
    gcs = gcs_factory(sim.address)
    assert gcs.set_rate(ATTITUDE, 200).result == 0
    gcs.drain(0.2)
    assert gcs.conn.recv_match(type="ATTITUDE", blocking=False) is None  # paused: no frame yet
    gcs.override(ch4=1500)
    first = gcs.recv("ATTITUDE", 1.0)
    assert first is not None
    # one frame, then the wait for its reply (the fallback is 2 s); running free through the 0.1 s delay
    # would be 20 more frames
    assert gcs.recv("ATTITUDE", 0.5) is None, "vehicle time ran on without a reply"
    gcs.override(ch4=1500)
    nxt = gcs.recv("ATTITUDE", 1.0)
    assert nxt is not None and nxt.time_boot_ms - first.time_boot_ms == 5  # one reply, one frame
