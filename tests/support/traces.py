"""Reading the recorded ArduSub SITL traces (../shared/ardusub-sitl-traces, README there) for replay tests.

Small on purpose: load a closed-loop CSV, cut one step out by its ``phase``, and the step figures the traces'
``closedloop.summary.txt`` lists (rise 10–90 %, overshoot, 5 % settling time, final value over the last 3 s),
plus the NISE of one normalized response against another. Responses are normalized: y = (x − x0)/step, so
1 is the target; t [s] from the first row of the phase.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

TRACES = Path(__file__).resolve().parents[2] / ".." / "shared" / "ardusub-sitl-traces"
"""Beside the checkout (CI and the helpers' worktrees); tests skip when it is absent."""

FloatArray = NDArray[np.float64]


def traces_dir() -> Path | None:
    """The traces folder, or None when it is not beside the checkout."""
    return TRACES if (TRACES / "README.md").is_file() else None


def load_closedloop(run: str) -> list[dict[str, str]]:
    """Rows of ``closedloop/<run>/closedloop.csv.gz`` (100 Hz, one row per ATTITUDE), as strings."""
    with gzip.open(TRACES / "closedloop" / run / "closedloop.csv.gz", "rt", newline="") as f:
        return list(csv.DictReader(f))


def load_events(run: str) -> list[dict[str, Any]]:
    """The ``events`` list of ``closedloop/<run>/closedloop.events.json`` (commands, params_in_use, ...)."""
    with open(TRACES / "closedloop" / run / "closedloop.events.json", encoding="utf-8") as f:
        events: list[dict[str, Any]] = json.load(f)["events"]
    return events


def cut_phase(
    rows: list[dict[str, str]], phase: str, column: str, occurrence: int = 0
) -> tuple[FloatArray, FloatArray]:
    """(t [s] from the phase's first row, column values) of the ``occurrence``-th run of rows with ``phase``.

    Time is vehicle time (``att_time_boot_ms``). Rows where the column is empty are dropped.
    """
    runs: list[list[dict[str, str]]] = []
    prev = None
    for r in rows:
        if r["phase"] == phase:
            if prev != phase:
                runs.append([])
            runs[-1].append(r)
        prev = r["phase"]
    if occurrence >= len(runs):
        raise ValueError(f"phase {phase!r} occurrence {occurrence} not in the trace ({len(runs)} found)")
    run = runs[occurrence]
    t0 = float(run[0]["att_time_boot_ms"])
    pts = [((float(r["att_time_boot_ms"]) - t0) / 1000.0, float(r[column])) for r in run if r[column] != ""]
    t, x = zip(*pts, strict=True)
    return np.asarray(t, dtype=np.float64), np.asarray(x, dtype=np.float64)


def normalize_heading(yaw_rad: FloatArray, yaw0_rad: float, step_rad: float) -> FloatArray:
    """y = (ψ − ψ0)/step with ψ unwrapped across ±π [1]."""
    d = np.unwrap(np.concatenate(([yaw0_rad], yaw_rad)))[1:] - yaw0_rad
    return np.asarray(d / step_rad, dtype=np.float64)


@dataclass(frozen=True)
class StepFigures:
    """Figures of one normalized step response (the summary's definitions)."""

    rise_s: float
    """First crossing of 0.9 minus first crossing of 0.1 [s]; NaN if not reached."""
    overshoot: float
    """max(y) − 1, at least 0 [1]."""
    settle_s: float
    """Last time |y − 1| > 0.05, NaN if it never came within 5 % for good (still out at the end) [s]."""
    final: float
    """Mean of y over the last 3 s [1]."""


def _first_crossing(t: FloatArray, y: FloatArray, level: float) -> float:
    idx = np.nonzero(y >= level)[0]
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    # linear interpolation between the samples around the crossing
    return float(t[i - 1] + (level - y[i - 1]) * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))


def step_figures(t: FloatArray, y: FloatArray, final_window_s: float = 3.0) -> StepFigures:
    """Rise 10–90 %, overshoot, 5 % settling time and final value of a normalized response."""
    rise = _first_crossing(t, y, 0.9) - _first_crossing(t, y, 0.1)
    out = np.nonzero(np.abs(y - 1.0) > 0.05)[0]
    if out.size == 0:
        settle = 0.0
    elif int(out[-1]) == y.size - 1:
        settle = math.nan
    else:
        settle = float(t[int(out[-1]) + 1])
    final = float(np.mean(y[t >= t[-1] - final_window_s]))
    return StepFigures(rise_s=rise, overshoot=max(0.0, float(np.max(y)) - 1.0), settle_s=settle, final=final)


def nise(t: FloatArray, y: FloatArray, t_ref: FloatArray, y_ref: FloatArray, window_s: float | None = None) -> float:
    """∫(y − y_ref)² dt / ∫(1 − y_ref)² dt over the reference's time base (up to ``window_s``) [1].

    The normalization of selfosc_mav.verify, with the recorded response as the model: 0 is identical, 1 is as far
    from it as not moving at all. ``y`` is interpolated onto ``t_ref``.
    """
    keep = t_ref <= (window_s if window_s is not None else t_ref[-1])
    tr, yr = t_ref[keep], y_ref[keep]
    yi = np.interp(tr, t, y)
    return float(np.trapezoid((yi - yr) ** 2, tr) / np.trapezoid((1.0 - yr) ** 2, tr))
