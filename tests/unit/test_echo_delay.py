"""The command-path delay from the override echo (selfosc_mav.ident.echo_delay).

Reference: synthetic relay switches and RC_CHANNELS reports with a known delay (analytic: each switch takes
effect exactly ``delay`` after its deciding sample; reports at a fixed rate with an offset phase).
"""

from __future__ import annotations

import math
import random

import pytest

from selfosc_mav.analysis import record_echo_delay
from selfosc_mav.experiment.record import RunRecord
from selfosc_mav.ident.echo_delay import MIN_SWITCHES, echo_delay, switch_times
from tests.support.fake_link import FakeLink, FakePlant


def _reports(switches: list[tuple[float, int]], delay_s: float, rate_hz: float, phase_s: float,
             t_end_s: float) -> tuple[list[float], list[int]]:
    """RC_CHANNELS at ``rate_hz`` showing, at each report time, the last switch applied by then."""
    times, values = [], []
    t = phase_s
    while t < t_end_s:
        applied = [pwm for ts, pwm in switches if ts + delay_s <= t]
        times.append(round(t, 3))  # time_boot_ms resolution
        values.append(applied[-1] if applied else 1500)
        t += 1.0 / rate_hz
    return times, values


def _switches(n: int, half_period_s: float = 0.8, seed: int = 0) -> list[tuple[float, int]]:
    rng = random.Random(seed)
    t, out = 1.0, []
    for k in range(n):
        t += half_period_s + rng.uniform(-0.05, 0.05)
        out.append((round(t, 3), 1620 if k % 2 == 0 else 1380))
    return out


def test_known_delay_is_bracketed_and_recovered_to_a_fraction_of_the_report_interval() -> None:
    switches = _switches(20)
    times, values = _reports(switches, delay_s=0.137, rate_hz=20.0, phase_s=0.013, t_end_s=20.0)
    est = echo_delay(switches, times, values)
    assert est is not None and est.switches == 20 and est.unmatched == 0
    assert est.lower_s <= 0.137 <= est.upper_s
    assert est.resolution_s == pytest.approx(0.05, abs=0.002)  # one report interval at 20 Hz
    # switch times jitter against the report grid, so the midpoints average toward the truth
    assert est.delay_s == pytest.approx(0.137, abs=0.012)
    assert 0.0 < est.std_s < 0.02


def test_zero_delay_applied_at_the_sample_itself() -> None:
    switches = _switches(8)
    times, values = _reports(switches, delay_s=0.0, rate_hz=50.0, phase_s=0.0, t_end_s=10.0)
    est = echo_delay(switches, times, values)
    assert est is not None and est.lower_s == pytest.approx(0.0, abs=1e-9) and est.upper_s <= 0.02 + 1e-9


def test_no_reports_or_too_few_switches_give_none() -> None:
    switches = _switches(10)
    assert echo_delay(switches, [], []) is None
    times, values = _reports(switches[: MIN_SWITCHES - 1], 0.05, 20.0, 0.0, 20.0)
    assert echo_delay(switches[: MIN_SWITCHES - 1], times, values) is None


def test_a_switch_never_echoed_before_the_next_is_unmatched_not_misattributed() -> None:
    switches = _switches(10)
    times, values = _reports(switches, delay_s=0.1, rate_hz=20.0, phase_s=0.0, t_end_s=20.0)
    # drop every report that shows the 4th switch's value between the 4th and 5th switch
    t4, t5 = switches[3][0], switches[4][0]
    kept = [(t, v) for t, v in zip(times, values, strict=True) if not (t4 < t <= t5 + 0.1)]
    est = echo_delay(switches, [t for t, _ in kept], [v for _, v in kept])
    assert est is not None and est.unmatched >= 1
    assert est.lower_s <= 0.1 <= est.upper_s


def test_mismatched_lengths_are_an_error() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        echo_delay([(1.0, 1600)], [1.0, 2.0], [1600])


def test_switch_times_start_at_the_relay() -> None:
    assert switch_times([0.0, 0.1, 0.2, 0.3, 0.4], [1500, 1600, 1600, 1400, 1400], start_index=2) == [(0.3, 1400)]


def test_fake_link_echo_is_recorded_by_the_relay_experiment() -> None:
    """FakeLink applies an override at once and reports RC_CHANNELS with every sample: each switch shows in
    the next report, one sample interval (20 ms at 50 Hz) after its deciding sample."""
    from selfosc_mav.experiment.plan import ExperimentPlan
    from selfosc_mav.experiment.relay_run import RelayExperiment
    from selfosc_mav.ident.relay import RelaySettings

    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, full_scale=600.0), sample_rate_hz=50.0, armed=True)
    plan = ExperimentPlan(axis="yaw", channel=4, relay=RelaySettings(math.radians(10.0), 0.5), settle_s=0.5,
                          max_duration_s=30.0, telemetry_rate_hz=50.0)
    record: RunRecord = RelayExperiment(link, plan).run().record
    assert record.echo_channel == 4 and len(record.echo_time_s) == record.relay_samples
    assert ("RC_CHANNELS", 50.0) in [(m, r) for m, r, _ in link.rate_requests]
    est = record_echo_delay(record)
    assert est is not None and est.switches >= 6
    assert est.lower_s == pytest.approx(0.0, abs=1e-9) and est.upper_s == pytest.approx(0.02, abs=1e-6)


def test_no_rc_channels_means_no_echo_and_no_delay() -> None:
    from selfosc_mav.experiment.plan import ExperimentPlan
    from selfosc_mav.experiment.relay_run import RelayExperiment
    from selfosc_mav.ident.relay import RelaySettings

    link = FakeLink(yaw=FakePlant(alpha=80.0, k_lin=300.0, full_scale=600.0), sample_rate_hz=50.0, armed=True,
                    rc_channels=False)
    plan = ExperimentPlan(axis="yaw", channel=4, relay=RelaySettings(math.radians(10.0), 0.5), settle_s=0.5,
                          max_duration_s=30.0, telemetry_rate_hz=50.0, require_pilot_watch=False)
    record = RelayExperiment(link, plan).run().record
    assert record.echo_time_s == [] and record_echo_delay(record) is None
