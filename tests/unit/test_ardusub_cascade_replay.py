"""The companion's simulation of the stock cascade (selfosc_mav.design.ardusub_cascade) against the recorded
firmware: ../shared/ardusub-sitl-traces/closedloop/{defaults, tuned_yaw_omega0_2, tuned_depth_omega0_0.8}, README
"Stock cascade in ALT_HOLD" and "Tuned sets".

The plant is the traces' SITL vehicle in the thruster map's force units (README "Yaw plant" / "Heave plant";
params/sim/ardusub_sitl_vectored.toml): ψ̈ = 192·u|u| − 26.4·ψ̇|ψ̇|, z̈ = 9.81·u|u| + 0.060 − 6.57·ż|ż|, past a
±25 µs dead band. The gains are the run's parameters in use (the defaults dump plus its PARAM_SET echoes); the
firmware's other parameters are read from the same dump. Each recorded step starts from a settled hold: the
simulation holds 20 s before its step. Figures (tests.support.traces, the summary's definitions) are computed from
the CSV, not copied. Depth is compared on y/final — invariant to the home-vs-origin offset of relative_alt — and
the step is the recorded displacement (the ±2 m steps: the nominal 2 m, which the clamp cuts to 1.11 / 1.33 m).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from selfosc_mav.design.ardusub_cascade import FirmwareSettings, simulate_steps
from selfosc_mav.design.ardusub_gains import DepthGains, YawGains
from selfosc_mav.design.model_function import model_function
from selfosc_mav.ident.actuator import ThrusterMap
from selfosc_mav.ident.plant import PlantModel
from tests.support import traces as tr

pytestmark = pytest.mark.skipif(tr.traces_dir() is None, reason=f"recorded firmware traces not found at {tr.TRACES}")

DEFAULTS_PARM = "ardusub-4.7.0-dev-2598e9d4-vectored-defaults.parm"
#: README "Yaw plant": 4 × 51.48 N × 0.25 m full scale over I = 0.268 kg·m², drag 7.08 N·m·s² (force units: /51.48)
YAW_PLANT = PlantModel(alpha=0.268 / 51.48, k_lin=0.0, k_quad=7.08 / 51.48)
#: README "Heave plant": 2 × 51.48 N over 10.5 kg, drag 6.57·10.5 N·s²/m², buoyancy +0.060 m/s² (x up: δ < 0)
HEAVE_PLANT = PlantModel(alpha=10.5 / 102.96, k_lin=0.0, k_quad=6.57 * 10.5 / 102.96, delta=-0.060 * 10.5 / 102.96)
#: SIM_Submarine: zero thrust for 1475 ≤ pwm ≤ 1525, 51.48 N·u|u| beyond (README "Yaw plant")
SITL_MAP = ThrusterMap(dead_band=25.0 / 400.0, exponent=2.0, source="profile")
SETTLE_S = 20.0
YAW_S = 15.0  # "re-sent every 0.5 s for 15 s" (README closedloop step 4)
DEPTH_S = 25.0  # "then 25 s of recording" (step 5)
DEPTH_PHASES = {1.0: "tool_depth_step_+1m", -1.0: "tool_depth_step_-1m", 2.0: "tool2m_depth_step_+2m",
                -2.0: "tool2m_depth_step_-2m"}  # fmt: skip


@cache
def _params(run: str) -> dict[str, float]:
    out: dict[str, float] = {}
    with open(tr.TRACES / "params" / DEFAULTS_PARM, encoding="utf-8") as f:
        for line in f:
            parts = line.split()
            if len(parts) == 2:
                out[parts[0]] = float(parts[1])
    out.update({e["name"]: float(e["echo"]) for e in tr.load_events(run) if e.get("event") == "param_set"})
    return out


def _figures(t: np.ndarray, y: np.ndarray) -> tr.StepFigures:
    return tr.step_figures(t, y)


def _close(ours: float, theirs: float, rel: float = 0.10, floor: float = 0.0) -> bool:
    if math.isnan(ours) or math.isnan(theirs):
        return math.isnan(ours) and math.isnan(theirs)
    return abs(ours - theirs) <= max(rel * abs(theirs), floor)


@pytest.mark.parametrize("run", ["defaults", "tuned_yaw_omega0_2"])
@pytest.mark.parametrize("deg", [30, -30])
def test_heading_step_matches_the_firmware(run: str, deg: int) -> None:
    params = _params(run)
    step = next(e for e in tr.load_events(run) if e["event"] == "heading_step" and e["deg"] == deg)
    t_rec, yaw = tr.cut_phase(tr.load_closedloop(run), f"tool_yaw_step_{deg:+d}", "yaw_rad")
    y_rec = tr.normalize_heading(yaw, step["yaw0"], math.radians(deg))
    gains = YawGains.from_params(params)
    sim = simulate_steps("yaw", [gains], YAW_PLANT, SITL_MAP, step=math.radians(deg), duration_s=YAW_S,
                         settings=FirmwareSettings.from_params(params), settle_s=SETTLE_S)  # fmt: skip
    ours, fw = _figures(sim.t, sim.y[0]), _figures(t_rec[t_rec <= YAW_S], y_rec[t_rec <= YAW_S])
    assert _close(ours.rise_s, fw.rise_s), (ours, fw)
    assert _close(ours.overshoot, fw.overshoot), (ours, fw)
    assert _close(ours.final, fw.final), (ours, fw)
    # 5 % settling: the defaults creep back into the band at ~14.5 s; the tuned set never settles (both NaN)
    assert _close(ours.settle_s, fw.settle_s), (ours, fw)
    # the dead-band creep to 33.4° at 7 s (defaults) and the tuned set's hunting (README)
    assert float(np.interp(7.0, sim.t, sim.y[0])) == pytest.approx(float(np.interp(7.0, t_rec, y_rec)), rel=0.03)
    assert tr.nise(sim.t, sim.y[0], t_rec, y_rec, YAW_S) <= 0.05
    # issue 12: the NISE against the model function (Bessel, ω0 2 and 3 over 15 s) within 5 points of the firmware's
    for omega0 in (2.0, 3.0):
        mf_t = np.linspace(0.0, YAW_S, 1501)
        ym = np.asarray(model_function("bessel", omega0).step_response(mf_t))
        ours_nise, fw_nise = tr.nise(sim.t, sim.y[0], mf_t, ym), tr.nise(t_rec, y_rec, mf_t, ym)
        assert ours_nise == pytest.approx(fw_nise, abs=0.05), (omega0, ours_nise, fw_nise)


@cache
def _depth_recorded(run: str, step_m: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(t, y/final, displacement [m], seconds at the servo limit) of a recorded depth step (x up)."""
    rows = tr.load_closedloop(run)
    t, alt = tr.cut_phase(rows, DEPTH_PHASES[step_m], "gpi_relative_alt_m")
    _, servo = tr.cut_phase(rows, DEPTH_PHASES[step_m], "servo5_us")
    moved = float(np.mean(alt[t >= t[-1] - 3.0])) - float(alt[0])
    saturated = float(np.sum(np.abs(servo - 1500.0) >= 398.0)) * float(np.median(np.diff(t)))
    return t, (alt - alt[0]) / moved, moved, saturated


DEPTH_CASES = [(run, step) for run in ("defaults", "tuned_depth_omega0_0.8") for step in (1.0, -1.0, 2.0, -2.0)]
#: The tuned set's descents overshoot 15–17 % here (and on the bundled simulator, tests/sim/test_replay_depth.py)
#: against the firmware's 12.2–12.5 %; the ascents and the stock steps match.
DESCENT_XFAIL = pytest.mark.xfail(strict=True, reason="tuned descent overshoots 15-17 % against the firmware's "
                                  "12.2-12.5 % (the bundled simulator does the same)")  # fmt: skip


@cache
def _depth_case(run: str, step_m: float) -> tuple[tr.StepFigures, tr.StepFigures, float, float]:
    """Our and the firmware's figures (y/final), the NISE between the two and the difference of their NISE against
    the Bessel model function of ω0 0.8 over 15 s (the verification's); checks the displacement and the time at
    the servo limit on the way."""
    params = _params(run)
    t_rec, y_rec, moved, sat_rec = _depth_recorded(run, step_m)
    size = -moved if abs(step_m) == 1.0 else step_m  # down is positive here; x (alt) is up
    sim = simulate_steps("heave", [DepthGains.from_params(params, "4.6")], HEAVE_PLANT, SITL_MAP, step=size,
                         duration_s=DEPTH_S, settings=FirmwareSettings.from_params(params),
                         settle_s=SETTLE_S)  # fmt: skip
    ours_moved = float(np.mean(sim.y[0][sim.t >= sim.t[-1] - 3.0])) * -size
    y = sim.y[0] * -size / ours_moved
    sat_ours = float(np.sum(np.abs(sim.u[0]) >= 1.0 - 2.0 / 400.0)) * float(sim.t[1] - sim.t[0])
    assert _close(ours_moved, moved), (ours_moved, moved)  # the ±2 m steps: the clamp (1.11 m, 1.33 m)
    assert _close(sat_ours, sat_rec, floor=0.05), (sat_ours, sat_rec)  # stock: ~0.45 s at 1100/1900 µs
    mf_t = np.linspace(0.0, 15.0, 1501)
    ym = np.asarray(model_function("bessel", 0.8).step_response(mf_t))
    gap = tr.nise(sim.t, y, mf_t, ym) - tr.nise(t_rec, y_rec, mf_t, ym)
    return _figures(sim.t, y), _figures(t_rec, y_rec), tr.nise(sim.t, y, t_rec, y_rec, 10.0), gap


@pytest.mark.parametrize(("run", "step_m"), DEPTH_CASES)
def test_depth_step_matches_the_firmware(run: str, step_m: float) -> None:
    ours, fw, nise, gap = _depth_case(run, step_m)
    assert _close(ours.rise_s, fw.rise_s), (ours, fw)
    assert _close(ours.settle_s, fw.settle_s), (ours, fw)
    assert nise <= 0.05
    assert abs(gap) <= 0.05  # issue 12: the predicted NISE within 5 points of the firmware's


OVERSHOOT_CASES = [pytest.param(run, step, marks=[DESCENT_XFAIL] if run != "defaults" and step > 0 else [])
                   for run, step in DEPTH_CASES]  # fmt: skip


@pytest.mark.parametrize(("run", "step_m"), OVERSHOOT_CASES)
def test_depth_step_overshoot_matches_the_firmware(run: str, step_m: float) -> None:
    ours, fw, *_ = _depth_case(run, step_m)
    # 10 %, or 2.5 points (the saturated stock steps overshoot 2 %; the tuned ascents 12–15 %)
    assert _close(ours.overshoot, fw.overshoot, floor=0.025), (ours, fw)
