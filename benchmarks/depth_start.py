"""Vehicle time of tune-depth from a start off the setpoint, on each bundled simulator profile (issue 13: "Depth
experiments start wherever the vehicle drifted"; target tune-depth <= 45 s of vehicle time).

For each profile the bundled simulator (lock-step, speedup 20) starts with the vehicle ``--off`` metres below the
profile's 5 m setpoint (a copy of params/sim/<profile>.toml with initial_depth_m changed), and the real command
line runs ``tune-depth --arm --dry-run`` against it. From the records: the depth where the first experiment
began, each experiment's depth approach (ALT_HOLD, ``approach_s``) and recorded time (settle + relay), and
their sum: the vehicle time the tune's experiments took. Vehicle time the simulator runs free between phases
(no override held: paced by --speedup while the companion connects, analyses or writes) is not counted: it is
wall time × 20 here, not the tune's.

    python benchmarks/depth_start.py                     # all bundled profiles, 5 m off
    python benchmarks/depth_start.py --profile falcon --off 5
    python benchmarks/depth_start.py --companion /path/to/other/checkout   # the same with another companion
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.testing import SimProcess  # noqa: E402

PROFILES = ("falcon", "videoray", "bluerov2_heavy")
SETPOINT_M = 5.0  # setpoint_depth_m of every bundled vehicle profile (params/vehicles/*.toml)


def run(profile: str, off_m: float, companion: Path) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        text = (ROOT / "params" / "sim" / f"{profile}.toml").read_text()
        text, n = re.subn(r"initial_depth_m = [0-9.]+", f"initial_depth_m = {SETPOINT_M + off_m}", text)
        assert n == 1, f"no initial_depth_m in params/sim/{profile}.toml"
        (tmp / "sim.toml").write_text(text)
        sim = SimProcess(["--profile", str(tmp / "sim.toml"), "--lockstep", "--speedup", "20"]).start()
        try:
            proc = subprocess.run([sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{sim.address}",
                                   "--profile", profile, "tune-depth", "--arm", "--quiet", "--dry-run", "--out",
                                   str(tmp / "out")], capture_output=True, text=True, cwd=companion, timeout=900)
        finally:
            sim.stop()
        records = [json.loads(p.read_text()) for p in sorted((tmp / "out").glob("*.record.json"))]
    rows = []
    for r in records:
        rows.append({"approach_s": r.get("approach_s") or 0.0, "recorded_s": r["time_s"][-1] - r["time_s"][0],
                     "relay_s": r["time_s"][-1] - r["time_s"][r["relay_start_index"]]})
    start = next((n for n in records[0]["notes"] if n.startswith("depth hold")), None) if records else None
    first = f"{-records[0]['value'][0]:.2f} m" if records else "—"
    return {"profile": profile, "code": proc.returncode, "experiments": rows, "first_record_at": first,
            "approach_note": start, "total_s": sum(r["approach_s"] + r["recorded_s"] for r in rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", choices=PROFILES, action="append")
    ap.add_argument("--off", type=float, default=5.0, help="metres below the setpoint at the start (5)")
    ap.add_argument("--companion", type=Path, default=ROOT, help="checkout whose selfosc_mav runs (this one)")
    args = ap.parse_args()
    print("| profile | exit | first record at | per experiment: approach + recorded (relay) [s] | total [s] |")
    print("|---|---|---|---|---|")
    for profile in args.profile or PROFILES:
        res = run(profile, args.off, args.companion)
        per = "; ".join(f"{e['approach_s']:.1f} + {e['recorded_s']:.1f} ({e['relay_s']:.1f})"  # type: ignore[index]
                        for e in res["experiments"])  # type: ignore[attr-defined]
        print(f"| {profile} | {res['code']} | {res['first_record_at']} | {per} | {res['total_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
