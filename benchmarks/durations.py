"""Vehicle time of tune-yaw and tune-depth on every bundled profile, from several starts, at several telemetry
rates (issue 13: "tune-yaw <= 30 s and tune-depth <= 45 s of vehicle time on every bundled profile, from any
start inside the envelope").

Per case the bundled simulator (lock-step, speedup 20) runs the sim profile of the same name as the companion
profile, with the start changed in a temporary copy (``initial_depth_m`` or ``initial_heading_deg``), and the
real command line runs ``tune-yaw|tune-depth --arm --verify --telemetry-rate HZ`` against it. Vehicle time is
read from the records: each experiment's depth approach in ALT_HOLD (``approach_s``) plus its recorded time
(settle + relay, transitions included; a chained experiment's copy of the one before's last second counted
once), summed over the experiments. Time the simulator runs free between
phases (no override held: the companion connecting, analysing, writing) and the verification step are not
counted; the verification's NISE is shown.

    python benchmarks/durations.py                                  # the whole matrix (54 runs)
    python benchmarks/durations.py --profiles falcon --axes depth --rates 20 --starts shallow deep
    python benchmarks/durations.py --autopilot ardusub --firmware 4.6 --profiles bluerov2_heavy
    python benchmarks/durations.py --noise 1 --latency 50 --json rows.json

Starts: depth ``shallow`` / ``deep`` = 0.5 m inside the companion profile's envelope ends, ``setpoint`` = the
profile's setpoint depth, or a depth in metres (``--starts 10``: 5 m below the bundled profiles' setpoint); yaw:
headings ``0``, ``90``, ``179`` degrees (179: the relay oscillates across ±180°).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.testing import SimProcess  # noqa: E402

PROFILES = ("falcon", "videoray", "bluerov2_heavy")
DEPTH_STARTS = ("shallow", "setpoint", "deep")
YAW_STARTS = ("0", "90", "179")
#: issue 13's targets [s of vehicle time]
TARGET_S = {"yaw": 30.0, "depth": 45.0}
#: noise levels as benchmarks/accuracy.py has them: (heading [deg], depth [m])
NOISE = {0: (0.0, 0.0), 1: (0.2, 0.01), 2: (0.5, 0.03)}


def start_value(profile: str, axis: str, start: str) -> float:
    """The start [m depth or deg heading] a start name means for the companion profile."""
    if axis == "yaw":
        return float(start)
    heave = tomllib.loads((ROOT / "params" / "vehicles" / f"{profile}.toml").read_text())["heave"]
    named = {"shallow": heave["min_depth_m"] + 0.5, "deep": heave["max_depth_m"] - 0.5,
             "setpoint": heave.get("setpoint_depth_m", 5.0)}
    return named[start] if start in named else float(start)  # else a depth [m]


def run(case: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    profile, axis, start, rate = case["profile"], case["axis"], case["start"], case["rate"]
    value = start_value(profile, axis, start)
    key = "initial_heading_deg" if axis == "yaw" else "initial_depth_m"
    t_wall = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        text = (ROOT / "params" / "sim" / f"{profile}.toml").read_text()
        text, n = re.subn(rf"{key} = -?[0-9.]+", f"{key} = {value}", text)
        assert n == 1, f"no {key} in params/sim/{profile}.toml"
        (tmp / "sim.toml").write_text(text)
        heading_noise, depth_noise = NOISE[args.noise]
        sim_args = ["--profile", str(tmp / "sim.toml"), "--lockstep", "--speedup", "20", "--seed", str(args.seed),
                    "--heading-noise-deg", str(heading_noise), "--depth-noise-m", str(depth_noise),
                    "--latency-s", str(args.latency / 1000.0)]
        if args.autopilot:
            sim_args += ["--autopilot", args.autopilot, "--firmware", args.firmware]
        sim = SimProcess(sim_args).start()
        try:
            cmd = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{sim.address}", "--profile", profile,
                   f"tune-{axis}", "--arm", "--quiet", "--telemetry-rate", str(rate), "--out", str(tmp / "out"),
                   "--json", str(tmp / "report.json")]
            cmd += ["--dry-run"] if args.no_verify else ["--verify"]
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=args.companion, timeout=900)
        finally:
            sim.stop()
        records = [json.loads(p.read_text()) for p in sorted((tmp / "out").glob("*.record.json"))]
        report = json.loads((tmp / "report.json").read_text()) if (tmp / "report.json").exists() else {}
    per = []
    end = -math.inf  # a chained record begins with the last second of the one before: counted once
    for r in records:
        t = r["time_s"]
        per.append({"approach_s": r.get("approach_s") or 0.0, "recorded_s": t[-1] - max(t[0], end) if t else 0.0,
                    "relay_s": t[-1] - t[r["relay_start_index"]] if len(t) > r["relay_start_index"] else 0.0,
                    "at": -r["setpoint"] if axis == "depth" and r.get("setpoint") is not None else None,
                    "stop": r.get("message", "").rsplit("stopped by ", 1)[-1] if r.get("outcome") == "complete"
                    else r.get("abort_reason")})
        end = t[-1] if t else end
    # where the tune found the vehicle (the simulator runs free at 20x while the companion connects: a heavy
    # vehicle may have sunk far from its start by then)
    found = None
    for note in records[0]["notes"] if records and axis == "depth" else []:
        m = re.search(r"the vehicle (?:was at|is at \() ?([0-9.]+) m", note)
        if m:
            found = float(m.group(1))
            break
    ver = report.get("verification") or {}
    return {**case, "start_value": value, "found_m": found, "code": proc.returncode, "experiments": per,
            "vehicle_s": sum(e["approach_s"] + e["recorded_s"] for e in per),
            "nise": ver.get("nise", math.nan), "wall_s": time.monotonic() - t_wall,
            "stderr": proc.stderr[-2000:] if proc.returncode not in (0, 1) else ""}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", nargs="+", choices=PROFILES, default=list(PROFILES))
    ap.add_argument("--axes", nargs="+", choices=("yaw", "depth"), default=["yaw", "depth"])
    ap.add_argument("--starts", nargs="+", help="start names (default: all of the axis: "
                    f"depth {' '.join(DEPTH_STARTS)}; yaw {' '.join(YAW_STARTS)})")
    ap.add_argument("--rates", nargs="+", type=float, default=[10.0, 20.0, 50.0], help="telemetry rates [Hz]")
    ap.add_argument("--noise", type=int, choices=sorted(NOISE), default=0, help="0 none, 1 0.2°/1 cm, 2 0.5°/3 cm")
    ap.add_argument("--latency", type=float, default=0.0, help="sensor latency [ms] (sim --latency-s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--autopilot", choices=("ardusub", "ipd"), help="sim --autopilot (default: the profile's)")
    ap.add_argument("--firmware", choices=("4.6", "4.7"), default="4.6")
    ap.add_argument("--no-verify", action="store_true", help="--dry-run instead of --verify")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--companion", type=Path, default=ROOT, help="checkout whose selfosc_mav runs (this one)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args()
    cases = [{"profile": p, "axis": a, "start": s, "rate": r}
             for p in args.profiles for a in args.axes
             for s in (args.starts or (DEPTH_STARTS if a == "depth" else YAW_STARTS))
             if s in (DEPTH_STARTS if a == "depth" else YAW_STARTS) for r in args.rates]
    print("| profile | axis | start | found at | Hz | exit | per experiment: [at m] approach + recorded (relay) [s], "
          "stop "
          "| vehicle s | NISE | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    with ThreadPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        for res in pool.map(lambda c: run(c, args), cases):
            rows.append(res)
            per = "; ".join((f"[{e['at']:.1f}] " if e["at"] is not None else "")
                            + f"{e['approach_s']:.1f} + {e['recorded_s']:.1f} ({e['relay_s']:.1f}), {e['stop']}"
                            for e in res["experiments"])
            unit = "m" if res["axis"] == "depth" else "°"
            flag = "" if res["vehicle_s"] <= TARGET_S[res["axis"]] else " **over**"
            found = f"{res['found_m']:.1f} m" if res["found_m"] is not None else "—"
            print(f"| {res['profile']} | {res['axis']} | {res['start']} ({res['start_value']:g} {unit}) | {found} | "
                  f"{res['rate']:g} | {res['code']} | {per} | {res['vehicle_s']:.1f}{flag} | "
                  f"{100 * res['nise']:.2f} % | {res['wall_s']:.0f} |", flush=True)
            if res["stderr"]:
                print(res["stderr"], file=sys.stderr)
    for axis in args.axes:
        got = [r["vehicle_s"] for r in rows if r["axis"] == axis]
        if got:
            print(f"- tune-{axis} <= {TARGET_S[axis]:g} s: worst {max(got):.1f} s "
                  f"({'met' if max(got) <= TARGET_S[axis] else 'NOT met'}; "
                  f"{sum(g > TARGET_S[axis] for g in got)}/{len(got)} over)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
