"""Issue 10 item 2 over real UDP: the release is confirmed by the vehicle's RC_CHANNELS echo.

The simulator runs with ``--override-expiry latch`` (ArduSub without an RC receiver keeps the last override
value when it expires or is released, reference §3.2) and ``RC_OVERRIDE_TIME`` = 1 s so the latch shows fast.
A drop filter in the lossy proxy takes out exactly the datagrams that matter.
"""

from __future__ import annotations

import importlib.util
import logging
import threading
import time
from collections.abc import Callable, Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from selfosc_mav.link.base import MODE_MANUAL
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.link.override_keeper import OverrideKeeper
from sim.pytest_plugin import SimFactory
from tests.support.lossy_proxy import LossyProxy
from tests.support.peers import ScriptedVehicle

pytestmark = pytest.mark.timeout(60)

needs_sim = pytest.mark.skipif(importlib.util.find_spec("sim") is None, reason="bundled simulator not available")


class OverrideDropper:
    """Drop filter: while ``armed``, drops up-going RC_CHANNELS_OVERRIDE datagrams whose channel ``ch`` value
    is in ``budget`` (value → how many more to drop)."""

    def __init__(self, ch: int) -> None:
        self.ch = ch
        self.armed = False
        self.budget: dict[int, int] = {}
        self.dropped: dict[int, int] = {}
        self._parser = mav2.MAVLink(None)
        self._parser.robust_parsing = True
        self._lock = threading.Lock()

    def __call__(self, data: bytes, direction: str) -> bool:
        if direction != "up" or not self.armed:
            return False
        with self._lock:
            msgs = self._parser.parse_buffer(bytearray(data)) or []
            for m in msgs:
                if m.get_type() != "RC_CHANNELS_OVERRIDE":
                    continue
                value = int(getattr(m, f"chan{self.ch}_raw"))
                if self.budget.get(value, 0) > 0:
                    self.budget[value] -= 1
                    self.dropped[value] = self.dropped.get(value, 0) + 1
                    return True
        return False


def wait_echo(
    link: MavlinkLink,
    ch: int,
    pred: Callable[[int], bool],
    timeout_s: float,
    keep_sending: dict[int, int] | None = None,
) -> int:
    """Wait until an RC_CHANNELS report of ``ch`` satisfies ``pred``; returns that PWM."""
    deadline = time.monotonic() + timeout_s
    last = -1
    while time.monotonic() < deadline:
        if keep_sending:
            link.send_override(keep_sending)
        for echo in link.channel_echoes(ch):
            last = echo.pwm_us
            if pred(echo.pwm_us):
                return echo.pwm_us
        time.sleep(0.05)
    raise AssertionError(f"RC_CHANNELS never satisfied the condition on channel {ch} (last {last})")


def wait_dropped(dropper: OverrideDropper, want: dict[int, int], timeout_s: float = 2.0) -> None:
    """The proxy filters in its own thread: wait until it has seen what was sent."""
    deadline = time.monotonic() + timeout_s
    while dropper.dropped != want and time.monotonic() < deadline:
        time.sleep(0.01)
    assert dropper.dropped == want


def latest_echo(link: MavlinkLink, ch: int, settle_s: float) -> int:
    time.sleep(settle_s)
    link.channel_echoes(ch)  # drop the backlog
    return wait_echo(link, ch, lambda pwm: True, 2.0)


@pytest.fixture
def sim_link(selfosc_sim: SimFactory) -> Iterator[tuple[MavlinkLink, OverrideDropper, LossyProxy]]:
    dropper = OverrideDropper(4)
    sim = selfosc_sim("--profile", "falcon", "--override-expiry", "latch")
    with LossyProxy(sim.address, drop_filter=dropper) as proxy:
        link = MavlinkLink.connect(f"udpout:{proxy.address}", timeout_s=10.0, release_timeout_s=3.0)
        try:
            link.write_param("RC_OVERRIDE_TIME", 1.0)
            link.request_rate("RC_CHANNELS", 20.0)
            link.set_mode(MODE_MANUAL)
            link.arm()
            link.channel_echoes(4)
            yield link, dropper, proxy
        finally:
            link.close()


@needs_sim
def test_lost_neutral_and_zero_latch_the_relay_value_unless_release_is_confirmed(
    sim_link: tuple[MavlinkLink, OverrideDropper, LossyProxy],
) -> None:
    link, dropper, _ = sim_link
    # 1. The fault, reproduced: a fire-and-forget release (neutral once, 0 three times) whose datagrams are all
    #    lost leaves the vehicle on the relay value after RC_OVERRIDE_TIME (latched), and it says False.
    wait_echo(link, 4, lambda pwm: pwm == 1700, 5.0, keep_sending={4: 1700})
    naive = OverrideKeeper(link.rc.send_raw, release_timeout_s=0.0)  # no monitor: cannot confirm
    naive._held = {4: 1700}
    link.rc.keeper._held.clear()  # the link's own keeper must not keep the relay value alive
    dropper.budget = {1500: 1, 0: 3}
    dropper.armed = True
    assert naive.release() is False
    wait_dropped(dropper, {1500: 1, 0: 3})
    assert latest_echo(link, 4, settle_s=1.6) == 1700  # expired and latched: still turning
    dropper.armed = False

    # 2. The fix: the first two neutrals and every 0 are lost; the release keeps sending neutral until
    #    RC_CHANNELS shows it, so the latched value is neutral, and it says True.
    wait_echo(link, 4, lambda pwm: pwm == 1650, 5.0, keep_sending={4: 1650})
    dropper.budget = {1500: 2, 0: 3}
    dropper.armed = True
    t0 = time.monotonic()
    assert link.release_override([4]) is True
    elapsed = time.monotonic() - t0
    wait_dropped(dropper, {1500: 3, 0: 6})  # 1 + 2 neutrals, 3 + 3 zeros dropped in all
    assert elapsed < 3.0
    assert latest_echo(link, 4, settle_s=1.6) == 1500  # after the override expired: neutral latched
    assert link.held_overrides == {}


@needs_sim
def test_release_on_a_dead_link_returns_false_within_its_deadline(
    sim_link: tuple[MavlinkLink, OverrideDropper, LossyProxy], caplog: pytest.LogCaptureFixture
) -> None:
    link, _, proxy = sim_link
    wait_echo(link, 4, lambda pwm: pwm == 1700, 5.0, keep_sending={4: 1700})
    proxy.blackout(30.0)
    t0 = time.monotonic()
    with caplog.at_level(logging.ERROR, logger="selfosc_mav.link.override_keeper"):
        assert link.release_override([4]) is False
    elapsed = time.monotonic() - t0
    assert 3.0 <= elapsed < 4.5  # release_timeout_s = 3 s, then the three 0s
    assert "may still apply the last override" in caplog.text
    assert link.held_overrides == {}


def test_release_confirmed_under_20_percent_loss_and_150ms() -> None:
    """20 % loss each way, 150 ± 30 ms, 10 seeds at once: the echo confirms the release well inside the 4 s
    default deadline (measured: median 0.5 s, max 0.7 s)."""
    from tests.link.test_protocol_lossy import in_threads

    def body(seed: int) -> None:
        peer = ScriptedVehicle()
        try:
            with LossyProxy(f"127.0.0.1:{peer.port}", loss=0.2, latency_s=0.15, jitter_s=0.03, seed=seed) as proxy:
                link = MavlinkLink.connect(f"udpout:{proxy.address}", timeout_s=15.0, system_id=1)
                try:
                    deadline = time.monotonic() + 10.0
                    while peer.rc[4] != 1800 and time.monotonic() < deadline:
                        link.send_override({4: 1800})
                        time.sleep(0.05)
                    assert peer.rc[4] == 1800
                    t0 = time.monotonic()
                    assert link.release_override([4]) is True
                    assert time.monotonic() - t0 < 3.0
                    time.sleep(0.4)
                    assert peer.rc[4] == 1500
                finally:
                    link.close()
        finally:
            peer.close()

    in_threads(range(10), body)
