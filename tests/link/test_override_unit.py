"""OverrideKeeper / OverrideSession / wire encoding, without sockets (injected clock and sender)."""

from __future__ import annotations

from collections.abc import Mapping

import pytest

from selfosc_mav.errors import ConfigError
from selfosc_mav.link.fake import FakeLink
from selfosc_mav.link.override import OverrideKeeper, OverrideSession, encode_override, validate_override
from selfosc_mav.link.params import float32, values_match

pytestmark = pytest.mark.timeout(10)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_encode_override_ignore_and_release_values() -> None:
    fields = encode_override({4: 1600, 3: 0, 10: 1550, 12: 0})
    assert len(fields) == 18
    assert fields[3] == 1600 and fields[2] == 0  # ch3 released (0 on 1-8)
    assert fields[0] == 65535 and fields[7] == 65535  # 1-8 ignore
    assert fields[9] == 1550 and fields[11] == 65534  # 9-18 release = 65534
    assert fields[8] == 0 and fields[17] == 0  # 9-18 ignore


@pytest.mark.parametrize("bad", [{0: 1500}, {19: 1500}, {4: 500}, {4: 3000}])
def test_validate_override_rejects(bad: Mapping[int, int]) -> None:
    with pytest.raises(ConfigError):
        validate_override(bad)


def test_keeper_keepalive_only_after_quiet_period() -> None:
    sent: list[dict[int, int]] = []
    clock = Clock()
    k = OverrideKeeper(lambda ch: sent.append(dict(ch)), keepalive_s=0.5, clock=clock)
    assert not k.tick()  # nothing held
    k.send({4: 1600})
    clock.t += 0.4
    assert not k.tick()
    k.send({4: 1620})  # an answer resets the quiet period
    clock.t += 0.45
    assert not k.tick()
    clock.t += 0.1
    assert k.tick()
    assert sent == [{4: 1600}, {4: 1620}, {4: 1620}]
    assert k.keepalive_count == 1
    k.send({4: 0})  # release via 0 → nothing held, no keep-alive
    clock.t += 5
    assert not k.tick()
    assert k.held == {}


def test_keeper_release_never_raises_and_sends_neutral_then_zero() -> None:
    sent: list[dict[int, int]] = []
    k = OverrideKeeper(lambda ch: sent.append(dict(ch)), clock=Clock())
    k.send({3: 1400, 4: 1700})
    k.release()
    assert sent[-2:] == [{3: 1500, 4: 1500}, {3: 0, 4: 0}]
    assert k.held == {}

    def dead(ch: Mapping[int, int]) -> None:
        raise OSError("link is gone")

    k2 = OverrideKeeper(dead, clock=Clock())
    k2._held = {4: 1700}
    k2.release()  # logs, does not raise
    assert k2.held == {}
    k2.close()


def test_session_over_fake_link_releases_and_answers_once() -> None:
    link = FakeLink()
    with OverrideSession(link, [4]) as s:
        sample = link.next_sample("yaw", 1.0)
        assert s.answer(sample, {4: 1600})
        assert not s.answer(sample, {4: 1700})
        with pytest.raises(ConfigError, match="not part of this session"):
            s.send({3: 1500})
    assert link.override_values(4) == [1600, 1500, 0]
    assert link.was_released([4])
    s.release()  # idempotent
    assert link.override_values(4) == [1600, 1500, 0]


def test_float32_comparison() -> None:
    assert values_match(0.1, float32(0.1))
    assert values_match(0.018, 0.018000001)  # within 2 ulp of float32
    assert not values_match(0.018, 0.0181)
    assert values_match(3, 3.0, 2)
    assert not values_match(3, 2.0, 2)
    assert not values_match(float("nan"), float("nan"))
