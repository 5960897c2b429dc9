"""The verification step's planning (transaction.GainTransaction.plan_step): the window rule and the depth step
kept inside ArduSub's position-error clamp."""

from __future__ import annotations

import math
from typing import Any

import pytest

from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.params import ParamReads
from selfosc_mav.transaction import (
    MIN_WINDOW_S,
    GainTransaction,
    StepPlan,
    position_error_clamp_m,
    verification_window_s,
)
from selfosc_mav.verify import StepGuard


def test_clamp_matches_the_firmware_steps() -> None:
    # traces README "Steps larger than about 1.1 m are cut short": ±2 m moved 1.11 m (P 3) and 1.33 m (P 1.74)
    assert position_error_clamp_m(3.0, 2.0, 2.0) == pytest.approx(1.111, abs=0.001)
    assert position_error_clamp_m(1.74, 2.0, 2.0) == pytest.approx(1.330, abs=0.001)
    # linear part of the sqrt controller (AP_Math inv_sqrt_controller): output/p below d_max/p
    assert position_error_clamp_m(3.0, 0.5, 2.0) == pytest.approx(0.5 / 3.0)


def test_window_rule() -> None:
    assert verification_window_s(2.0) == MIN_WINDOW_S  # 12/ω0 = 6 s: the firmware still hunts at 15 s
    assert verification_window_s(0.5) == pytest.approx(24.0)


class _Link:
    def __init__(self, values: dict[str, float]) -> None:
        self.values = values
        self.reads: list[list[str]] = []

    def read_params(self, names: Any, timeout_s: float = 5.0) -> ParamReads:
        names = list(names)
        self.reads.append(names)
        return ParamReads(values={n: self.values[n] for n in names if n in self.values},
                          unanswered=[n for n in names if n not in self.values])


FIRMWARE = {"PILOT_SPEED_UP": 200.0, "PILOT_SPEED_DN": 0.0, "PILOT_ACCEL_Z": 200.0}


def _plan(axis: str, step: float, duration_s: float | None = None, **kw: Any) -> StepPlan:
    mf = model_function("bessel", 1.0)
    return StepPlan(axis=axis, model_function=mf, step=step,  # type: ignore[arg-type]
                    duration_s=duration_s if duration_s is not None else 12.0 / mf.omega0_rad_s,
                    nise_threshold=0.1, guard=StepGuard(channel=3), **kw)


def _transaction(values: dict[str, float], planned: dict[str, float]) -> GainTransaction:
    return GainTransaction(_Link(values), planned)  # type: ignore[arg-type]


def test_default_window_is_replaced_and_an_explicit_one_kept() -> None:
    tx = _transaction({}, {"IPD_Z_KP": 1.0})
    assert tx.plan_step(_plan("heave", 1.0)).duration_s == MIN_WINDOW_S
    assert tx.plan_step(_plan("heave", 1.0, 5.0)).duration_s == 5.0
    assert tx.plan_step(_plan("heave", 1.0, explicit_duration=True)).duration_s == pytest.approx(12.0)


def test_ipd_dialect_reads_nothing_and_keeps_the_step() -> None:
    tx = _transaction({}, {"IPD_Z_KP": 1.0})
    assert tx.plan_step(_plan("heave", 1.8)).step == 1.8
    assert tx.link.reads == []  # type: ignore[attr-defined]


def test_a_step_beyond_the_clamp_is_cut_with_a_note(caplog: pytest.LogCaptureFixture) -> None:
    # the new P (read back) is 4: clamp = 1 + 2/(2·16) = 1.0625 m, 90 % = 0.956 m
    tx = _transaction({**FIRMWARE, "PSC_POSZ_P": 4.0}, {"PSC_POSZ_P": 4.0})
    plan = tx.plan_step(_plan("heave", 1.0))
    assert plan.step == pytest.approx(0.9 * (1.0 + 2.0 / 32.0))
    assert any("1.062 m" in n and "PSC_POSZ_P = 4" in n for n in tx.notes), tx.notes
    assert not any(r.levelname == "WARNING" for r in caplog.records)  # the default step: no warning


def test_an_explicit_step_beyond_the_clamp_is_cut_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    tx = _transaction({**FIRMWARE, "PSC_D_POS_P": 1.74}, {"PSC_D_POS_P": 1.74})
    plan = tx.plan_step(_plan("heave", 2.0))  # the firmware moved 1.33 m of a 2 m step at P 1.74
    assert plan.step == pytest.approx(0.9 * 1.330, abs=0.001)
    assert any(r.levelname == "WARNING" and "--verify-step" in r.getMessage() for r in caplog.records)


def test_a_step_that_fits_is_kept() -> None:
    tx = _transaction({**FIRMWARE, "PSC_POSZ_P": 1.74}, {"PSC_POSZ_P": 1.74})
    assert tx.plan_step(_plan("heave", 1.0)).step == 1.0  # 1.0 ≤ 0.9 · 1.33
    tx = _transaction({**FIRMWARE, "PSC_POSZ_P": 3.0}, {"PSC_POSZ_P": 3.0})
    assert tx.plan_step(_plan("heave", 1.0)).step == 1.0  # the firmware's defaults: 0.9 · 1.111 = 1.000 m
    assert tx.notes == []


def test_unreadable_limits_keep_the_step_with_a_note() -> None:
    tx = _transaction({"PSC_POSZ_P": 3.0}, {"PSC_POSZ_P": 3.0})
    assert tx.plan_step(_plan("heave", 1.5)).step == 1.5
    assert any("not known" in n for n in tx.notes)


def test_yaw_is_not_clamped() -> None:
    tx = _transaction(FIRMWARE, {"ATC_ANG_YAW_P": 6.0})
    assert tx.plan_step(_plan("yaw", math.radians(30.0))).step == pytest.approx(math.radians(30.0))


def _with_backup(tx: GainTransaction, backup: dict[str, float]) -> GainTransaction:
    tx._backup = backup  # what back_up() read from the vehicle before the write
    return tx


def test_the_comparison_step_fits_the_previous_gains_clamp_too() -> None:
    # new P 1.74 (clamp 1.33 m, a 1 m step fits), previous P 4 (clamp 1 + 2/32 = 1.0625 m): the previous gains
    # would see a 1 m step cut short, so both get 0.9 · 1.0625 = 0.956 m (issue 12 notes: "Comparison step on
    # previous gains sized with new P only")
    tx = _with_backup(_transaction({**FIRMWARE, "PSC_POSZ_P": 1.74}, {"PSC_POSZ_P": 1.74}), {"PSC_POSZ_P": 4.0})
    plan = tx.plan_step(_plan("heave", 1.0))
    assert plan.step == pytest.approx(0.9 * (1.0 + 2.0 / 32.0))
    assert any("PSC_POSZ_P = 4 (previous)" in n and "given to both gain sets" in n for n in tx.notes), tx.notes
    # the new gains' clamp is the smaller one: it sizes the step, as before
    tx = _with_backup(_transaction({**FIRMWARE, "PSC_POSZ_P": 4.0}, {"PSC_POSZ_P": 4.0}), {"PSC_POSZ_P": 1.74})
    assert tx.plan_step(_plan("heave", 1.0)).step == pytest.approx(0.9 * (1.0 + 2.0 / 32.0))
    assert any("PSC_POSZ_P = 4 (new)" in n for n in tx.notes), tx.notes


def test_without_a_comparison_only_the_new_gains_size_the_step() -> None:
    # --revert-on-fail: the previous gains are never stepped, so their clamp does not matter
    tx = _with_backup(_transaction({**FIRMWARE, "PSC_POSZ_P": 1.74}, {"PSC_POSZ_P": 1.74}), {"PSC_POSZ_P": 4.0})
    assert tx.plan_step(_plan("heave", 1.0, revert_on_fail=True)).step == 1.0
    assert tx.notes == []
