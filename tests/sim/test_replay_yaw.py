"""Replay of the recorded ArduSub SITL heading steps (../shared/ardusub-sitl-traces/closedloop/, README "Stock
cascade in ALT_HOLD" and "Tuned sets") on ``--autopilot ardusub`` with the ``ardusub_sitl_vectored`` profile.

In-process, at the firmware's 400 Hz (SCHED_LOOP_RATE 400 in the traces' parameter dump): the hold of
sim.ardusub_yaw on the plant of sim.physics, with the parameters the run reports in ``params_in_use`` and the
same command timeline as ``closedloop.events.json``: ALT_HOLD, the +30° target re-sent every 0.5 s until
``attitude_target_stopped``, 12 s without messages (the 5 s timeout and the return to the previous heading), the
−30° step the same way. The recorded figures are computed from the CSV by tests.support.traces, not copied.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from sim.ardusub_common import LowPass2p
from sim.ardusub_yaw import ArduSubYawHold
from sim.params import ParamStore, param_table
from sim.physics import Plant
from sim.profile import load_profile
from sim.testing import SimProcess
from tests.sim.conftest import Gcs
from tests.support import traces as tr

DT = 1.0 / 400.0  # SCHED_LOOP_RATE 400 (params/ardusub-4.7.0-dev-2598e9d4-vectored-defaults.parm)
RESEND_S = 0.5  # traces README, closedloop step 4: "re-sent every 0.5 s for 15 s"
SEND_FOR_S = 15.0
PWM_PER_U = 400.0  # traces README: servo = 1500 ± 400·u (AP_Motors6DOF, linear thrust → PWM)
RUNS = ("defaults", "tuned_yaw_omega0_2")

needs_traces = pytest.mark.skipif(tr.traces_dir() is None, reason=f"recorded firmware traces not found at {tr.TRACES}")


@dataclass
class Replayed:
    """One step of the replay: t [s] from the step command, y normalized, u (yaw command, −1..1), while the
    target was re-sent; ``after_t`` [s from the stop], ``after_y``: the 12 s without messages that followed."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    after_t: np.ndarray
    after_y: np.ndarray


def _params(events: list[dict[str, Any]]) -> dict[str, float]:
    values = dict(ParamStore(table=param_table("ardusub", "4.6")).values)
    values.update(next(e for e in events if e["event"] == "params_in_use")["values"])
    return values


def _plant(heading_deg: float) -> Plant:
    profile = load_profile("ardusub_sitl_vectored")
    yaw = profile.yaw.model_copy(update={"initial_heading_deg": heading_deg})
    return Plant(profile.model_copy(update={"yaw": yaw}), DT)


def replay(run: str) -> dict[int, Replayed]:
    """Both heading steps of ``run`` on the simulator, keyed by the step in degrees."""
    events = tr.load_events(run)
    rows = tr.load_closedloop(run)
    t_mode = next(e for e in events if e["event"] == "mode" and e["mode"] == "ALT_HOLD")["att_time_boot_ms"] / 1e3
    steps = [e for e in events if e["event"] == "heading_step"]
    stops = [e["att_time_boot_ms"] / 1e3 for e in events if e["event"] == "attitude_target_stopped"]
    t_end = stops[-1] + 12.0  # README step 4: "nothing is sent for 12 s"
    row = min(rows, key=lambda r: abs(float(r["att_time_boot_ms"]) / 1e3 - t_mode))
    plant = _plant(math.degrees(float(row["yaw_rad"])))  # the heading ALT_HOLD engaged on
    hold = ArduSubYawHold("YAW", True, _params(events))
    hold.engage(plant.measure().heading_rad, 0.0, 0.0)  # the override was released (all 0) before ALT_HOLD
    t_steps = [s["att_time_boot_ms"] / 1e3 for s in steps]
    # the target is the heading at the step ± the step (README step 4), here the simulator's own heading
    # "re-sent every 0.5 s for 15 s": at 0, 0.5, ..., 14.5 s; attitude_target_stopped is logged ~0.6 s later
    sends = sorted((t0 + k * RESEND_S, i) for i, t0 in enumerate(t_steps) for k in range(round(SEND_FOR_S / RESEND_S)))
    x0 = [math.nan] * len(steps)
    out: list[list[tuple[float, float, float]]] = [[] for _ in steps]
    i_send = 0
    for k in range(round((t_end - t_mode) / DT)):
        now = t_mode + k * DT
        while i_send < len(sends) and sends[i_send][0] <= now + 1e-9:
            i = sends[i_send][1]
            if math.isnan(x0[i]):
                x0[i] = plant.heading_unwrapped_rad
            hold.set_attitude_target(x0[i] + math.radians(steps[i]["deg"]))
            i_send += 1
        m = plant.measure()
        u = hold.update(m.heading_rad, m.yaw_rate_rad_s, DT)
        plant.step(u, 0.0)
        for i, (t0, stop) in enumerate(zip(t_steps, stops, strict=True)):
            if t0 <= now < stop + 12.0:
                y = (plant.heading_unwrapped_rad - x0[i]) / math.radians(steps[i]["deg"])
                out[i].append((now + DT - t0, y, u))
    result = {}
    for s, pts, t0, stop in zip(steps, out, t_steps, stops, strict=True):
        t, y, u = (np.asarray(c, dtype=np.float64) for c in zip(*pts, strict=True))
        on = t <= stop - t0
        result[s["deg"]] = Replayed(t[on], y[on], u[on], t[~on] - (stop - t0), y[~on])
    return result


def recorded(run: str, deg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, y, t_servo, |servo1 − 1500| [µs]) of the recorded step; SERVO_OUTPUT_RAW came at 50 Hz, t_servo is
    its own vehicle time from the step command [s]."""
    events = tr.load_events(run)
    step = next(e for e in events if e["event"] == "heading_step" and e["deg"] == deg)
    rows = tr.load_closedloop(run)
    t, yaw = tr.cut_phase(rows, f"tool_yaw_step_{deg:+d}", "yaw_rad")
    _, servo = tr.cut_phase(rows, f"tool_yaw_step_{deg:+d}", "servo1_us")
    _, servo_us = tr.cut_phase(rows, f"tool_yaw_step_{deg:+d}", "servo_time_usec")
    y = tr.normalize_heading(yaw, step["yaw0"], math.radians(deg))
    t_servo, first = np.unique(servo_us / 1e6 - step["att_time_boot_ms"] / 1e3, return_index=True)
    return t, y, t_servo, np.abs(servo[first] - 1500.0)


@pytest.fixture(scope="module")
def replays() -> dict[str, dict[int, Replayed]]:
    return {run: replay(run) for run in RUNS}


def _close(ours: float, theirs: float, rel: float = 0.10) -> bool:
    return (math.isnan(ours) and math.isnan(theirs)) or abs(ours - theirs) <= rel * abs(theirs)


@needs_traces
@pytest.mark.parametrize("run", RUNS)
@pytest.mark.parametrize("deg", [30, -30])
def test_heading_step_matches_the_firmware(replays: dict[str, dict[int, Replayed]], run: str, deg: int) -> None:
    t_rec, y_rec, t_servo, servo_rec = recorded(run, deg)
    ours = replays[run][deg]
    fig_rec, fig_ours = tr.step_figures(t_rec, y_rec), tr.step_figures(ours.t, ours.y)
    assert _close(fig_ours.rise_s, fig_rec.rise_s), (fig_ours, fig_rec)
    assert _close(fig_ours.overshoot, fig_rec.overshoot), (fig_ours, fig_rec)
    assert _close(fig_ours.final, fig_rec.final), (fig_ours, fig_rec)
    # 5 % settling: the defaults creep back into the band at ~14.5 s; the tuned set never settles (NaN)
    assert _close(fig_ours.settle_s, fig_rec.settle_s), (fig_ours, fig_rec)
    # the dead-band creep (defaults: 33.4° at 7 s, README) and the hunting at 15 s (tuned: final 0.92–0.94)
    assert _close(float(np.interp(7.0, ours.t, ours.y)), float(np.interp(7.0, t_rec, y_rec)), 0.03)
    assert tr.nise(ours.t, ours.y, t_rec, y_rec) <= 0.05
    # output: the peak servo offset (ours sampled when SERVO_OUTPUT_RAW was: the peak is a 20 ms D kick)
    servo_ours = np.abs(np.interp(t_servo, ours.t, ours.u)) * PWM_PER_U
    assert _close(float(np.max(servo_ours)), float(np.max(servo_rec))), (np.max(servo_ours), np.max(servo_rec))
    outside_ours, outside_rec = np.mean(servo_ours > 25.0), np.mean(servo_rec > 25.0)  # dead band ±25 µs
    assert _close(float(outside_ours), float(outside_rec), 0.2), (outside_ours, outside_rec)
    assert float(np.max(np.abs(ours.u))) < 1.0 and float(np.max(servo_rec)) < 400.0  # neither saturates


@needs_traces
@pytest.mark.parametrize("run", RUNS)
@pytest.mark.parametrize("deg", [30, -30])
def test_target_timeout_returns_to_the_previous_heading(replays: dict[str, dict[int, Replayed]], run: str,
                                                        deg: int) -> None:  # fmt: skip
    """mode_althold.cpp run_pre: 5 s after the last SET_ATTITUDE_TARGET, back to last_pilot_heading (the heading
    ALT_HOLD engaged on); the recording's "tool_yaw_after_target_stops" phase (summary: defaults y 1.02 at
    +4.5 s, 0.0 at +6 s)."""
    events = tr.load_events(run)
    steps = [e for e in events if e["event"] == "heading_step"]
    occurrence = next(i for i, e in enumerate(steps) if e["deg"] == deg)
    t, yaw = tr.cut_phase(tr.load_closedloop(run), "tool_yaw_after_target_stops", "yaw_rad", occurrence)
    y = tr.normalize_heading(yaw, steps[occurrence]["yaw0"], math.radians(deg))
    ours = replays[run][deg]
    assert float(np.interp(3.5, ours.after_t, ours.after_y)) > 0.85  # still held (timeout from the last message)
    assert float(np.interp(8.0, ours.after_t, ours.after_y)) == pytest.approx(float(np.interp(8.0, t, y)), abs=0.1)
    assert tr.nise(ours.after_t, ours.after_y, t, y) <= 0.05


@needs_traces
def test_heading_step_over_mavlink(start_sim: Callable[..., SimProcess], gcs_factory: Callable[..., Gcs]) -> None:
    """`selfosc-sim --profile ardusub_sitl_vectored --autopilot ardusub --firmware 4.6`: the +30° step of the
    defaults run, commanded as the recording did (SET_ATTITUDE_TARGET mask 71, re-sent every 0.5 s)."""
    speedup = 4.0
    sim = start_sim("--profile", "ardusub_sitl_vectored", "--autopilot", "ardusub", "--firmware", "4.6",
                    "--speedup", str(speedup))  # fmt: skip
    gcs = gcs_factory(sim.address)
    assert gcs.recv("HEARTBEAT", 5) is not None
    assert gcs.set_rate(30, 50).result == 0  # ATTITUDE at 50 Hz
    assert gcs.command(400, 1).result == 0
    assert gcs.command(176, 1, 2).result == 0  # ALT_HOLD
    gcs.drain(1.0 / speedup)  # 1 s of vehicle time: the holds engaged (250 ms centred sticks)
    att = gcs.recv("ATTITUDE", 2.0)
    assert att is not None
    yaw0, step = att.yaw, math.radians(30.0)
    q = [math.cos((yaw0 + step) / 2), 0.0, 0.0, math.sin((yaw0 + step) / 2)]
    t0 = att.time_boot_ms
    next_send = 0
    ts, ys = [], []
    while True:
        m = gcs.recv("ATTITUDE", 2.0)
        assert m is not None
        if m.time_boot_ms >= next_send:
            gcs.mav.set_attitude_target_send(0, 1, 1, 71, q, 0, 0, 0, 0.5)
            next_send = m.time_boot_ms + round(RESEND_S * 1000)
        ts.append((m.time_boot_ms - t0) / 1e3)
        ys.append(math.remainder(m.yaw - yaw0, 2 * math.pi) / step)
        if ts[-1] > 8.0:
            break
    t, y = np.asarray(ts), np.asarray(ys)
    t_rec, y_rec, _, _ = recorded("defaults", 30)
    ours, fw = tr.step_figures(t, y), tr.step_figures(t_rec, y_rec)
    assert _close(ours.rise_s, fw.rise_s), (ours, fw)
    # the creep to 33.4° at 7 s (README, "Stock cascade in ALT_HOLD")
    assert _close(float(np.interp(7.0, t, y)), float(np.interp(7.0, t_rec, y_rec)), 0.03)


def test_gyro_filter_is_a_butterworth_at_the_cutoff() -> None:
    # LowPassFilter2p: unity at DC, −3 dB (1/√2) at the cutoff; 20 Hz sampled at 400 Hz as the hold runs it
    f = LowPass2p(20.0)
    assert [f.apply(1.0, DT) for _ in range(400)][-1] == pytest.approx(1.0)
    f = LowPass2p(20.0)
    out = [f.apply(math.sin(2 * math.pi * 20.0 * k * DT), DT) for k in range(4000)]
    assert max(out[2000:]) == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert LowPass2p(0.0).apply(0.3, DT) == 0.3  # INS_GYRO_FILTER 0: no filter
