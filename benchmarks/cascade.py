"""The stock ArduSub cascade's predicted verification NISE against the one measured on the bundled simulator (issue
12: "the tool's own prediction of the cascade's step must match the (now faithful) simulator within 5 percentage
points"; issue 13: stock-ArduSub gains chosen on the identified nonlinear plant), and how long the choice takes.

Per simulator profile and axis, with the TRUE plant of the profile (in its thrusters' force units: α, drag and bias
over the full-scale force; the thruster map from its ``[*.thrusters]``):

1. ``map_design(axis, design, "4.6", actuator=, plant=, settings=)`` on the I-PD design for the companion profile's
   model function (``--vehicle``, default bluerov2_heavy: Bessel ω0 1.0 yaw, 0.8 depth): the search's wall time,
   the tuned gains and their predicted NISE;
2. ``python -m sim --profile P --autopilot ardusub --firmware 4.6 --lockstep --speedup S``; the stock gains as the
   simulator boots with them (read back, with the firmware settings the prediction needs) and their predicted NISE;
   (wall time and this process's CPU time: on a shared machine the CPU time is what an idle one would take);
3. for the stock and the tuned gains (written by PARAM_SET): the vehicle armed in MANUAL at neutral for 3 s (as
   the experiments release it), then the companion's own verification step (selfosc_mav.verify, in ALT_HOLD, the
   step and window transaction.plan_step would choose) — the measured NISE.

``--identified``: offline, on the plants the companion identified in the recorded firmware runs
(../shared/ardusub-sitl-traces/companion/*/ *.report.json, command units: no thruster map identified yet), the
linear mapping's gains and the simulation-chosen ones, each simulated on the TRUE SITL plant and map (the
companion's cascade simulation, which the table above shows within a point of the simulator): what the choice
gives before the thruster map is identified.

``--e2e``: what a user gets, end to end, default options: per simulator profile, axis and firmware,
``python -m sim --profile P --lockstep --speedup 20 [--autopilot ardusub --firmware F]`` and
``python -m selfosc_mav --connect udpout:... --profile bluerov2_heavy tune-yaw|tune-depth --arm --verify --out DIR``
(one at a time); from the report: ω0 and why, the cascade's predicted NISE (tuned and stock), the measured NISE, the
stock gains' measured NISE when the new ones missed (``verification.baseline_nise``), the exit code. Firmware
``ipd`` runs the simulator's native I-PD (no ``--autopilot``).

Usage::

    python3 benchmarks/cascade.py                                 # both sim profiles, both axes
    python3 benchmarks/cascade.py --profiles ardusub_sitl_vectored --axes yaw --json cascade.json
    python3 benchmarks/cascade.py --identified
    python3 benchmarks/cascade.py --e2e --profiles bluerov2_heavy --firmwares 4.6 4.7 ipd --out runs/e2e
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from selfosc_mav.config import load_profile as load_vehicle
from selfosc_mav.design.ardusub import map_design
from selfosc_mav.design.ardusub_cascade import FirmwareSettings, simulated_nise, verification_plan
from selfosc_mav.design.ardusub_gains import (
    DEPTH_DEFAULTS_46,
    YAW_DEFAULTS,
    DepthGains,
    Gains,
    YawGains,
)
from selfosc_mav.design.ipd import design_ipd
from selfosc_mav.design.model_function import ModelFunction, model_function
from selfosc_mav.ident.plant import PlantModel
from selfosc_mav.link.base import MODE_MANUAL
from selfosc_mav.link.mavlink import MavlinkLink
from selfosc_mav.verify import verify_step_response
from sim.testing import SimProcess
from tests.support.sim_truth import true_plant

#: The firmware parameters FirmwareSettings reads (the yaw ones and the ≤ 4.6 depth ones).
SETTINGS_NAMES = ("ATC_ACCEL_Y_MAX", "ATC_RATE_Y_MAX", "ATC_SLEW_YAW", "ATC_RATE_FF_ENAB", "INS_GYRO_FILTER",
                  "ATC_RAT_YAW_FF", "ATC_RAT_YAW_FLTT", "ATC_RAT_YAW_FLTE", "ATC_RAT_YAW_FLTD", "PILOT_SPEED_UP",
                  "PILOT_SPEED_DN", "PILOT_ACCEL_Z", "PSC_VELZ_FLTE", "PSC_ACCZ_FF", "PSC_ACCZ_FLTE")  # fmt: skip
RELEASED_S = 3.0  # vehicle seconds at neutral in MANUAL before the verification enters ALT_HOLD


def measure(sim_profile: str, axis: str, gains: dict[str, float], mf: ModelFunction, step: float, window_s: float,
            speedup: float, firmware: str = "4.6") -> tuple[float, dict[str, float]]:  # fmt: skip
    """The verification NISE on the simulator with ``gains`` written (none: its boot gains), and the parameters
    read before the write (the ≤ 4.6 depth names: read them on a 4.6 simulator)."""
    names = [*SETTINGS_NAMES, *(YAW_DEFAULTS if axis == "yaw" else DEPTH_DEFAULTS_46)] if firmware == "4.6" else []
    with SimProcess(["--profile", sim_profile, "--autopilot", "ardusub", "--firmware", firmware, "--lockstep",
                     "--speedup", str(speedup)]) as sim:  # fmt: skip
        link = MavlinkLink.connect(f"udpout:{sim.address}", timeout_s=10.0)
        try:
            link.write_param("FS_GCS_ENABLE", 0.0)
            params = link.read_params(names).values if names else {}
            for name, value in gains.items():
                link.write_param(name, value)
            link.request_rate("ATTITUDE" if axis == "yaw" else "GLOBAL_POSITION_INT", 100.0)
            link.set_mode(MODE_MANUAL)
            link.arm()
            first = link.next_sample(axis, 3.0)  # type: ignore[arg-type]
            while link.next_sample(axis, 3.0).time_s - first.time_s < RELEASED_S:  # type: ignore[arg-type]
                pass
            result = verify_step_response(link, axis, mf, step, window_s, threshold=1.0)  # type: ignore[arg-type]
        finally:
            link.close()
    return result.nise, params


def gains_of(axis: str, params: dict[str, float]) -> Gains:
    return YawGains.from_params(params) if axis == "yaw" else DepthGains.from_params(params, "4.6")


def run_case(sim_profile: str, axis: str, vehicle: str, speedup: float) -> dict[str, Any]:
    ax = load_vehicle(vehicle).for_axis(axis)
    mf = model_function(ax.model_function, ax.omega0_rad_s)
    plant, actuator = true_plant(sim_profile, axis)
    structure = "affine" if plant.k_lin > 0 and plant.k_quad > 0 else ("nonlinear" if plant.k_quad > 0 else "linear")
    design = design_ipd(alpha=plant.alpha, k_lin=plant.k_lin, k_quad=plant.k_quad, delta=plant.delta,
                        structure=structure, model_fn=mf)  # fmt: skip
    # the stock gains and the firmware settings as the simulator has them
    plan = _plan(axis, mf, gains_of(axis, {}), FirmwareSettings())
    nise_stock_meas, params = measure(sim_profile, axis, {}, mf, *plan, speedup)
    settings = FirmwareSettings.from_params(params)
    stock = gains_of(axis, params)
    nise_stock_pred = float(simulated_nise(axis, [stock], plant, actuator, mf, settings=settings)[0][0])
    t0, c0 = time.perf_counter(), time.process_time()
    mapping = map_design(axis, design, "4.6", actuator=actuator, plant=plant, settings=settings)
    search_s, search_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    tuned = gains_of(axis, {**params, **mapping.params})
    nise_tuned_meas, _ = measure(sim_profile, axis, mapping.params, mf, *_plan(axis, mf, tuned, settings), speedup)
    return {"sim_profile": sim_profile, "axis": axis, "omega0": mf.omega0_rad_s, "stock_params": params,
            "tuned_params": mapping.params, "search_s": search_s, "search_cpu_s": search_cpu_s,
            "stock": {"predicted": nise_stock_pred, "measured": nise_stock_meas},
            "tuned": {"predicted": mapping.nise_predicted, "measured": nise_tuned_meas},
            "linear_prediction_of_stock": map_design(axis, design, "4.6").nise_defaults}  # fmt: skip


def identified_cases() -> int:
    """The ``--identified`` table (module docstring)."""
    root = Path(__file__).resolve().parents[1] / ".." / "shared" / "ardusub-sitl-traces" / "companion"
    if not root.is_dir():
        print(f"no traces at {root}")
        return 1
    print(f"{'run':20} {'axis':5} {'w0':>4} {'stock':>7} {'linear map':>10} {'chosen: pred':>12} {'true':>7}")
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        report = json.loads(next(run.glob("*.report.json")).read_text())
        axis, ident, model = report["axis"], report["identified"], report["design"]["model"]
        mf = model_function(model["kind"], model["omega0"])
        plant = PlantModel(ident["alpha"], ident["k_lin"], ident["k_quad"], ident["delta"])
        design = design_ipd(alpha=plant.alpha, k_lin=plant.k_lin, k_quad=plant.k_quad, delta=plant.delta,
                            structure=report["design"]["structure"], model_fn=mf)  # fmt: skip
        linear, chosen = map_design(axis, design, "4.6"), map_design(axis, design, "4.6", plant=plant)
        true, actuator = true_plant("ardusub_sitl_vectored", axis)
        stock = YawGains.from_params({}) if axis == "yaw" else DepthGains(3.0, 8.0, 0.2, 0.4)  # sub.parm defaults
        on_true = simulated_nise(axis, [stock, linear.gains, chosen.gains], true, actuator, mf)[0]
        row = f"{run.name:20} {axis:5} {mf.omega0_rad_s:4g} {on_true[0]:7.1%} {on_true[1]:10.1%} "
        print(row + f"{chosen.nise_predicted:12.1%} {on_true[2]:7.1%}", flush=True)
    return 0


def e2e_case(sim_profile: str, axis: str, firmware: str, out: Path, vehicle: str = "bluerov2_heavy",
             speedup: float = 20.0, stock: bool = False) -> dict[str, Any]:  # fmt: skip
    """One end-to-end tune with default options (module docstring, ``--e2e``): the report's figures; ``stock``:
    also the stock gains' verification step at the chosen model function on a fresh simulator, where the tune did
    not already give it (``stock_measured``)."""
    sim_args = ["--profile", sim_profile, "--lockstep", "--speedup", f"{speedup:g}"]
    if firmware != "ipd":
        sim_args += ["--autopilot", "ardusub", "--firmware", firmware]
    command = "tune-yaw" if axis == "yaw" else "tune-depth"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with SimProcess(sim_args) as sim:
        cli = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{sim.address}", "--profile", vehicle,
               command, "--arm", "--verify", "--out", str(out)]  # fmt: skip
        done = subprocess.run(cli, capture_output=True, text=True, timeout=3600.0, check=False)
    (out / "cli-output.txt").write_text(done.stdout + "\n--- stderr ---\n" + done.stderr)
    row: dict[str, Any] = {"sim_profile": sim_profile, "axis": axis, "firmware": firmware, "exit": done.returncode,
                           "wall_s": time.perf_counter() - t0}  # fmt: skip
    reports = sorted(out.glob("*.report.json"))
    if reports:
        report = json.loads(reports[-1].read_text())
        design, mapping = report.get("design") or {}, report.get("dialect_mapping") or {}
        verification, choice = report.get("verification") or {}, design.get("omega0_choice") or {}
        row.update(omega0=(design.get("model") or {}).get("omega0"), limited_by=choice.get("limited_by"),
                   reason=choice.get("reason"), predicted=mapping.get("nise_predicted"),
                   stock_predicted=mapping.get("nise_defaults"), measured=verification.get("nise"),
                   stock_measured=verification.get("baseline_nise"))  # fmt: skip
        if stock and firmware != "ipd" and row["stock_measured"] is None and verification:
            mf = model_function(design["model"]["kind"], design["model"]["omega0"])
            row["stock_measured"] = measure(sim_profile, "yaw" if axis == "yaw" else "heave", {}, mf,
                                            verification["step"], float(verification["time_s"][-1]), speedup,
                                            firmware)[0]  # fmt: skip
    return row


def e2e_cases(profiles: list[str], axes: list[str], firmwares: list[str], out: Path, vehicle: str,
              stock: bool = False) -> list[dict[str, Any]]:  # fmt: skip
    """The ``--e2e`` table, one tune at a time."""
    rows = []
    print(f"{'sim profile':22} {'axis':5} {'fw':4} {'w0':>5} {'limit':10} {'pred':>7} {'meas':>7} {'stock p':>7} "
          f"{'stock m':>7} exit")  # fmt: skip
    for prof in profiles:
        for axis in axes:
            for fw in firmwares:
                r = e2e_case(prof, axis, fw, out / f"{prof}-{axis}-{fw}", vehicle, stock=stock)
                rows.append(r)

                def pct(key: str, row: dict[str, Any] = r) -> str:
                    return "-" if row.get(key) is None else f"{100 * row[key]:.2f}%"

                print(f"{prof:22} {axis:5} {fw:4} {r.get('omega0') or 0:5.3g} {r.get('limited_by') or 'profile':10} "
                      f"{pct('predicted'):>7} {pct('measured'):>7} {pct('stock_predicted'):>7} "
                      f"{pct('stock_measured'):>7} {r['exit']}", flush=True)  # fmt: skip
    return rows


def _plan(axis: str, mf: ModelFunction, gains: Gains, settings: FirmwareSettings) -> tuple[float, float]:
    steps, window = verification_plan(axis, mf, [gains], settings)
    return float(steps[0]), window


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profiles", nargs="+", default=["ardusub_sitl_vectored", "bluerov2_heavy"])
    ap.add_argument("--axes", nargs="+", default=["yaw", "heave"])
    ap.add_argument("--vehicle", default="bluerov2_heavy", help="companion profile (model function)")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--identified", action="store_true", help="the traces' identified plants, offline")
    ap.add_argument("--e2e", action="store_true", help="end-to-end tunes with default options (module docstring)")
    ap.add_argument("--firmwares", nargs="+", default=["4.6", "4.7"], help="--e2e: 4.6, 4.7 and/or ipd")
    ap.add_argument("--stock", action="store_true", help="--e2e: also measure the stock gains' step")
    ap.add_argument("--out", type=Path, default=Path("runs/cascade-e2e"), help="--e2e: the runs' folders")
    args = ap.parse_args(argv)
    if args.identified:
        return identified_cases()
    if args.e2e:
        rows = e2e_cases(args.profiles, args.axes, args.firmwares, args.out, args.vehicle, args.stock)
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
        return 0 if all(r["exit"] in (0, 3, 4) for r in rows) else 1
    rows = []
    print(f"{'sim profile':24} {'axis':5} {'gains':6} {'predicted':>9} {'measured':>9} {'diff pp':>8}  search")
    for prof in args.profiles:
        for axis in args.axes:
            r = run_case(prof, axis, args.vehicle, args.speedup)
            rows.append(r)
            for kind in ("stock", "tuned"):
                p, m = r[kind]["predicted"], r[kind]["measured"]
                linear = r["linear_prediction_of_stock"]
                extra = (f"{r['search_s']:.1f} s wall, {r['search_cpu_s']:.1f} s CPU" if kind == "tuned" else
                         f"(linear said {linear:.1%})")  # fmt: skip
                print(f"{prof:24} {axis:5} {kind:6} {p:9.1%} {m:9.1%} {100 * (p - m):+8.1f}  {extra}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    worst = max(abs(r[k]["predicted"] - r[k]["measured"]) for r in rows for k in ("stock", "tuned"))
    print(f"worst |predicted - measured|: {100 * worst:.1f} pp (target 5)")
    return 0 if math.isfinite(worst) else 1


if __name__ == "__main__":
    raise SystemExit(main())
