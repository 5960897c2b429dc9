"""The command path's delay, measured from the override echo in RC_CHANNELS.

The relay decides each command from a sample stamped with vehicle time t_k. The vehicle reports the RC input
it applies (ArduPilot's RC_CHANNELS carries the overridden value) with its own timestamps, so the first
report showing the new value after a switch bounds, in vehicle time, when the command took effect: after the
last report still showing the old value (or t_k, if later) and no later than the first one showing the new.
The delay from t_k to that moment is the whole command path: the sample's trip to the companion, the
companion's reaction and the command's trip back. It does not see the lag of the measurement itself (a
sensor or estimator that reports the state of some time ago under a current stamp); only the output-error
fit (:mod:`selfosc_mav.ident.refine`) sees the whole loop, so this measurement is its lower bound.

With reports every Δ seconds each switch is located to within Δ; the mean over many switches of the
interval's midpoint is unbiased for a delay that is uncorrelated with the report phase (the normal case on
a real network) and is reported with that resolution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pydantic import BaseModel, ConfigDict, computed_field

#: Fewer matched switches than this and no delay is reported.
MIN_SWITCHES = 3

#: A report within this many µs of the commanded PWM shows the command (the vehicle's rounding).
PWM_MATCH_US = 1


class EchoDelay(BaseModel):
    """Command-path delay from the override echo (vehicle seconds); JSON: the fields and ``resolution_s``."""

    model_config = ConfigDict(frozen=True, use_attribute_docstrings=True)

    delay_s: float
    """Mean over switches of the midpoint of the interval in which each switch took effect."""
    lower_s: float
    """Mean of the intervals' lower ends: a delay the loop certainly has (on average)."""
    upper_s: float
    """Mean of the intervals' upper ends."""
    std_s: float
    """Standard error of ``delay_s`` from the scatter of the midpoints (0 if they all agree)."""
    switches: int
    """Relay switches located in the echo."""
    unmatched: int
    """Switches whose new value never showed in a report before the next switch."""

    @computed_field  # type: ignore[prop-decorator]
    @property
    def resolution_s(self) -> float:
        """Mean width of the intervals (about the report interval)."""
        return self.upper_s - self.lower_s


def switch_times(time_s: Sequence[float], pwm_us: Sequence[int], start_index: int = 0) -> list[tuple[float, int]]:
    """(vehicle time of the deciding sample, new PWM) for every change of the commanded PWM from ``start_index``."""
    out: list[tuple[float, int]] = []
    for i in range(max(start_index, 1), len(pwm_us)):
        if pwm_us[i] != pwm_us[i - 1]:
            out.append((time_s[i], pwm_us[i]))
    return out


def echo_delay(
    switches: Sequence[tuple[float, int]],
    echo_time_s: Sequence[float],
    echo_pwm_us: Sequence[int],
) -> EchoDelay | None:
    """Locate each relay switch in the echo and average the delays (module docstring).

    Parameters
    ----------
    switches : sequence of (float, int)
        Vehicle time of the sample each new command was decided from, and its PWM [µs], in time order
        (:func:`switch_times`).
    echo_time_s, echo_pwm_us : sequence
        RC_CHANNELS reports of the relay's channel: vehicle time [s] and PWM [µs], in arrival order.

    Returns
    -------
    EchoDelay or None
        None when fewer than :data:`MIN_SWITCHES` switches were located (no RC_CHANNELS, too slow a report
        rate for the oscillation, or a vehicle that does not echo overrides).
    """
    if len(echo_time_s) != len(echo_pwm_us):
        raise ValueError(f"echo times and values differ in length: {len(echo_time_s)} vs {len(echo_pwm_us)}")
    echoes = sorted(zip(echo_time_s, echo_pwm_us, strict=True), key=lambda e: e[0])
    lows: list[float] = []
    highs: list[float] = []
    unmatched = 0
    j = 0
    for k, (t_switch, pwm) in enumerate(switches):
        t_next = switches[k + 1][0] if k + 1 < len(switches) else math.inf
        while j < len(echoes) and echoes[j][0] < t_switch:
            j += 1
        last_old = t_switch
        m = j
        while m < len(echoes) and echoes[m][0] <= t_next and abs(echoes[m][1] - pwm) > PWM_MATCH_US:
            last_old = echoes[m][0]
            m += 1
        if m >= len(echoes) or echoes[m][0] > t_next:
            unmatched += 1
            continue
        lows.append(last_old - t_switch)
        highs.append(echoes[m][0] - t_switch)
        j = m
    n = len(lows)
    if n < MIN_SWITCHES:
        return None
    mids = [0.5 * (lo + hi) for lo, hi in zip(lows, highs, strict=True)]
    mean = sum(mids) / n
    var = sum((x - mean) ** 2 for x in mids) / (n - 1)
    return EchoDelay(delay_s=mean, lower_s=sum(lows) / n, upper_s=sum(highs) / n, std_s=math.sqrt(var / n),
                     switches=n, unmatched=unmatched)
