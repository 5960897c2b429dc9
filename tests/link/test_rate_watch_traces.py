"""RateWatch on the real firmware's record behind MAVProxy --streamrate 4 (no re-request was made in that run):
it sees the fall at once, names it, and declares the rate lost after the grace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from selfosc_mav.link.rate_watch import RateWatch

TRACES = Path(__file__).resolve().parents[2] / ".." / "shared" / "ardusub-sitl-traces"
#: ArduSub SITL through MAVProxy with its default --streamrate 4 (traces README "Companion through MAVProxy as
#: a router"): 100 Hz asked and measured (99.8 Hz), then 4 Hz after MAVProxy's periodic REQUEST_DATA_STREAM.
RECORD = TRACES / "companion" / "yaw_default" / "yaw-20261216T141655Z-exp1.record.json"


class NoEffect:
    """The run that was recorded made no request after its pre-check: count what the watch would ask."""

    def __init__(self) -> None:
        self.asked: list[tuple[str, float]] = []

    def request_rate(self, message: str, rate_hz: float) -> None:
        self.asked.append((message, rate_hz))


@pytest.mark.skipif(not RECORD.exists(), reason=f"the firmware traces are not beside the checkout ({RECORD})")
def test_the_mavproxy_reset_in_the_firmware_record_is_seen_and_lost() -> None:
    record = json.loads(RECORD.read_text())
    link = NoEffect()
    watch = RateWatch(link, "ATTITUDE", 100.0, min_fraction=0.8, grace_s=3.0)
    statuses = [watch.check(t) for t in record["time_s"]]
    first_low = statuses.index("low")
    # the record's first 250 ms spacing ends at sample 394 (time_s[393] = 15.102 s, the last 100 Hz sample)
    assert first_low == 394
    assert link.asked[0] == ("ATTITUDE", 100.0)
    assert "lost" in statuses
    assert record["time_s"][statuses.index("lost")] - 15.102 == pytest.approx(3.0, abs=0.3)
    text = watch.lost_message()
    assert "fell from 100 Hz to 4.0 Hz" in text and "vehicle time 15.102 s" in text
    (episode,) = watch.episodes
    assert episode.end_s is None and episode.lowest_hz == pytest.approx(4.0, rel=0.25)
