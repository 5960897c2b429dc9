"""A relay experiment under a drifting current (issue 13): extended while the cycle drifts, warned, and fitted
with a varying bias to the plant's truth (FakeLink; FALCON yaw, paper Table 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from selfosc_mav.analysis import record_segment
from selfosc_mav.enums import StopReason, Structure
from selfosc_mav.experiment.relay_run import RelayExperiment
from selfosc_mav.ident.drift import is_drift_note
from selfosc_mav.ident.estimators import estimate_parameters
from selfosc_mav.ident.refine import refine
from selfosc_mav.ident.relay import RelaySettings
from tests.support.fake_link import FakeLink, FakePlant
from tests.unit.test_relay_experiment import RATE_HZ, yaw_plan

# FALCON yaw, paper Table 1 (I_r 80, k_r 300 in N·m units) through a 600 N·m full scale; relay C = 300 N·m.
ALPHA, K_LIN, FULL_SCALE = 80.0, 300.0, 600.0
# The target current: 30 % of the relay amplitude (0.3 · 300 N·m), period 45 s.
CURRENT_N_M, CURRENT_PERIOD_S = 90.0, 45.0


@dataclass
class DriftingPlant(FakePlant):
    """FakePlant whose δ is a current δ(t) = A sin(2πt/T + φ), t its own time (sim/physics.py's current)."""

    amplitude: float = 0.0
    period_s: float = 45.0
    phase: float = 1.0
    t: float = field(default=0.0, init=False)

    def step(self, u: float, dt: float, substeps: int) -> None:
        self.delta = self.amplitude * math.sin(2 * math.pi * (self.t + 0.5 * dt) / self.period_s + self.phase)
        super().step(u, dt, substeps)
        self.t += dt


def _link(amplitude: float) -> FakeLink:
    plant = DriftingPlant(alpha=ALPHA, k_lin=K_LIN, full_scale=FULL_SCALE, noise_std=math.radians(0.1),
                          amplitude=amplitude, period_s=CURRENT_PERIOD_S)  # fmt: skip
    return FakeLink(yaw=plant, sample_rate_hz=RATE_HZ / 4, armed=True)


# Two 30 s relay runs at 50 Hz and three output-error fits: ~25 s of CPU, minutes on a loaded machine.
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_drifting_current_extends_warns_and_the_varying_bias_fits_the_truth() -> None:
    plan = yaw_plan(max_duration_s=30.0, telemetry_rate_hz=RATE_HZ / 4, max_cycles=6)
    drifting = RelayExperiment(_link(CURRENT_N_M), plan).run()
    # held until the time limit (a stationary FALCON yaw stops after ~7 cycles, 12 s: test_relay_experiment)
    assert drifting.stop_reason == StopReason.TIME_LIMIT
    assert drifting.record.relay_duration_s() >= 30.0
    notes = [n for n in drifting.record.notes if is_drift_note(n)]
    assert len(notes) == 1 and notes[0].startswith("the yaw limit cycle was not stationary")
    # without the extension it stops early, as before
    early = RelayExperiment(_link(CURRENT_N_M), yaw_plan(max_duration_s=30.0, telemetry_rate_hz=RATE_HZ / 4,
                                                          max_cycles=6, extend_while_drifting=False)).run()  # fmt: skip
    assert early.stop_reason != StopReason.TIME_LIMIT and not early.record.notes
    # the fit with a varying bias: α and k_x within 10 % of Table 1 (normalized by the full scale)
    relay = RelaySettings(hysteresis=math.radians(10.0), amplitude=0.5)
    est = estimate_parameters(drifting.limit_cycle, relay, delay_s=0.5 * 4 / RATE_HZ)
    fit = refine(record_segment(drifting.record), structure=Structure.LINEAR, alpha=est.alpha, k_lin=est.k_lin,
                 k_quad=est.k_quad, delta=est.delta)  # fmt: skip
    assert "varying bias" in fit.message
    assert fit.alpha * FULL_SCALE == pytest.approx(ALPHA, rel=0.10)
    assert fit.k_lin * FULL_SCALE == pytest.approx(K_LIN, rel=0.10)
    constant = refine(record_segment(drifting.record), structure=Structure.LINEAR, alpha=est.alpha,
                      k_lin=est.k_lin, k_quad=est.k_quad, delta=est.delta, bias="off")  # fmt: skip
    assert fit.rms_residual < 0.5 * constant.rms_residual
