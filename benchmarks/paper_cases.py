"""Paper cases through the real loop: for each case, identified values against the paper and the simulator's
truth, with the vehicle time and wall time each tune took (issue 4).

Each case starts the bundled simulator (lock-step) on 127.0.0.1:0, runs the real command line
(`selfosc-mav ... tune-yaw|tune-depth --arm --verify --json ...`) against it over UDP, and reads the JSON
report. The truth comes from params/sim/<profile>.toml (the benchmark may know it; the companion does not).

    python benchmarks/paper_cases.py            # all three cases, Markdown table on stdout
    python benchmarks/paper_cases.py --case falcon-yaw
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.testing import SimProcess  # noqa: E402


@dataclass(frozen=True)
class Case:
    name: str
    profile: str
    command: str
    axis: str
    table: str
    # The paper's printed estimates for the identification experiment (row 1 of its table).
    paper: dict[str, float]


CASES = [
    Case("falcon-yaw", "falcon", "tune-yaw", "yaw", "Table 2",
         {"X_m": 14.0, "omega": 3.722, "alpha": 78.97, "k_lin": 298.48, "k_quad": 385.66}),
    Case("falcon-heave", "falcon", "tune-depth", "heave", "Table 4",
         {"X_m": 0.664, "omega": 1.405, "alpha": 127.79, "k_lin": 205.75, "k_quad": 259.94, "delta": 10.0}),
    Case("videoray-yaw", "videoray", "tune-yaw", "yaw", "Table 6",
         {"X_m": 35.12, "omega": 1.32, "alpha": 0.98, "k_lin": 0.896, "k_quad": 1.305}),
]


TRUTH_KEYS = {  # our names -> the simulator profile's keys (units in their names)
    "yaw": {"alpha": "inertia_kg_m2", "k_lin": "k_r_N_m_s_per_rad", "k_quad": "k_rr_N_m_s2_per_rad2",
            "delta": "bias_N_m"},
    "heave": {"alpha": "mass_kg", "k_lin": "k_w_N_s_per_m", "k_quad": "k_ww_N_s2_per_m2", "delta": "bias_N"},
}


def truth(profile: str, axis: str) -> dict[str, float]:
    raw = tomllib.loads((ROOT / "params" / "sim" / f"{profile}.toml").read_text())
    section = raw[axis]
    return {ours: float(section[theirs]) for ours, theirs in TRUTH_KEYS[axis].items() if theirs in section}


def run_case(case: Case, out: Path) -> dict[str, Any]:
    report_path = out / f"{case.name}.json"
    args = ["--profile", case.profile, "--lockstep", "--speedup", "20", "--params-file", str(out / "sim.parm")]
    with SimProcess(args) as sim:
        t0 = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{sim.address}", "--profile", case.profile,
             case.command, "--arm", "--verify", "--quiet", "--out", str(out), "--json", str(report_path)],
            capture_output=True, text=True, timeout=600, cwd=ROOT,
        )
        wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{case.name}: exit {proc.returncode}\n{proc.stderr}")
    report: dict[str, Any] = json.loads(report_path.read_text())
    report["_wall_s"] = wall
    return report


def pct(value: float, reference: float) -> str:
    if reference == 0:
        return f"{value:.4g} (ref 0)"
    return f"{value:.4g} ({(value - reference) / abs(reference):+.1%})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", choices=[c.name for c in CASES], action="append", help="run only these cases")
    args = parser.parse_args()
    cases = [c for c in CASES if not args.case or c.name in args.case]
    print("| case | quantity | paper | describing function (vs paper) | sim truth | refined, used by the design "
          "(vs truth) |")
    print("|---|---|---|---|---|---|")
    timing = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            out = Path(tmp) / case.name
            out.mkdir()
            report = run_case(case, out)
            # The paper's tables are describing-function numbers of its first experiment (X_m/x_a nearest 1.5).
            exp = report["experiments"][0]
            fs = report["full_scale"]
            df = {k: v * fs for k, v in exp["estimates"].items()}
            used = report["identified_physical"]
            true = truth(case.profile, case.axis)
            deg = 57.29577951308232 if case.axis == "yaw" else 1.0
            rows = [
                ("X_m", exp["amplitude"] * deg, case.paper["X_m"], None, None),
                ("ω [rad/s]", exp["frequency_rad_s"], case.paper["omega"], None, None),
                ("α", df["alpha"], case.paper["alpha"], true.get("alpha"), used["alpha"]),
                ("k_lin", df["k_lin"], case.paper["k_lin"], true.get("k_lin"), used["k_lin"]),
                ("k_quad", df["k_quad"], case.paper["k_quad"], true.get("k_quad"), used["k_quad"]),
            ]
            if "delta" in case.paper:
                rows.append(("δ", df["delta"], case.paper["delta"], true.get("delta"), used["delta"]))
            for name, value, paper, tru, refined in rows:
                vs_truth = pct(refined, tru) if tru is not None and refined is not None else "—"
                print(f"| {case.name} ({case.table}) | {name} | {paper:.4g} | {pct(value, paper)} | "
                      f"{'—' if tru is None else f'{tru:.4g}'} | {vs_truth} |")
            vehicle_s = sum(e["duration_s"] for e in report["experiments"])
            nise = report["verification"]["nise"] if report.get("verification") else float("nan")
            timing.append((case.name, report["model_choice"].get("structure", "—"), report["model"], vehicle_s,
                           report["_wall_s"], nise))
    print()
    print("| case | paper's rule | model used | relay vehicle time [s] | wall time of the whole tune [s] | "
          "verification NISE |")
    print("|---|---|---|---|---|---|")
    for name, paper_choice, model, vehicle_s, wall_s, nise in timing:
        print(f"| {name} | {paper_choice} | {model} | {vehicle_s:.1f} | {wall_s:.1f} | {nise:.3%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
