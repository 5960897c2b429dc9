"""The verification step's planning (transaction.GainTransaction.plan_step): the window rule."""

from __future__ import annotations

from typing import Any

import pytest

from selfosc_mav.design.model_function import model_function
from selfosc_mav.link.params import ParamReads
from selfosc_mav.transaction import (
    MIN_WINDOW_S,
    GainTransaction,
    StepPlan,
    verification_window_s,
)
from selfosc_mav.verify import StepGuard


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
