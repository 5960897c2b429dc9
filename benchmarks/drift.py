"""Drift benchmark (issue 13): the full tune against the simulator with a slowly varying current.

Each case starts the bundled simulator (lock-step, speed-up 20, the profile's own thrusters, noise and
latency) with a sinusoidal current on the tuned axis, δ(t) = δ + A·sin(2πt/T + φ) (sim/README.md "Current"),
whose amplitude A is a fraction of the relay's force (``--fraction`` 0.3 = 30 % of fs·(f(C) − f(−C))/2 at the
profile's smallest relay amplitude C), runs ``selfosc-mav tune-yaw``/``tune-depth`` against it and compares the
report's identified α and drag curve with the simulator's truth (:func:`benchmarks.accuracy.truth`, in
normalized command units, or :func:`~benchmarks.accuracy.truth_force_units` when the report's thruster map is
non-linear and its estimates are in the map's force units, as :func:`benchmarks.accuracy.evaluate` does; drag
as the RMS curve error over one oscillation, :func:`benchmarks.accuracy.drag_error`).

"with" runs the companion of this checkout; ``--compare-root PATH`` also runs the companion of another
checkout (e.g. ``/work/main``, without the drift handling) against the same simulator, seed and current, for
the "without" columns. The simulator is always this checkout's (older ones have no heave current).

Columns: α and drag errors of ``identified`` (what the design uses); τ the fitted transport delay (the
simulator has none beyond the profile's latency); stop = the relay experiments' stop reasons; s = vehicle
seconds of relay; warn = whether a record or the report carries a drift warning.

Usage::

    python3 benchmarks/drift.py                                   # falcon + bluerov2_heavy, yaw + heave, 2 seeds
    python3 benchmarks/drift.py --compare-root /work/main --seeds 3
    python3 benchmarks/drift.py --profiles falcon --axes yaw --seeds 1 --fraction 0.3 --period 45

Never part of the test run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy import Case, _dump_toml, drag_error, mapped, thruster_map, truth, truth_force_units

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ("falcon", "bluerov2_heavy")
DRIFT_WORDS = ("not stationary", "drift")


@dataclass(frozen=True)
class DriftCase:
    profile: str
    axis: str
    seed: int
    fraction: float
    period_s: float

    @property
    def label(self) -> str:
        return f"{self.profile}-{self.axis}-A{100 * self.fraction:g}%-T{self.period_s:g}s-s{self.seed}"


def relay_amplitude(profile: str, axis: str) -> float:
    """The smallest relay amplitude C of the companion's vehicle profile for ``axis`` (normalized command).

    The smallest: the current is then at most ``fraction`` of every experiment's relay (FALCON heave's 100 N
    and 200 N experiments get 30 N at 30 %).
    """
    data = tomllib.loads((ROOT / "params" / "vehicles" / f"{profile}.toml").read_text())
    ax = data[axis]
    return min(float(e["amplitude"]) if "amplitude" in e else float(e["amplitude_physical"]) / ax["full_scale"]
               for e in ax["experiments"])  # fmt: skip


def current_amplitude(sim: dict[str, Any], axis: str, c: float, fraction: float) -> float:
    """``fraction`` of the relay's force at amplitude C: fs·(f(C) − f(−C))/2 [N·m or N]."""
    ax = sim[axis]
    fs = ax["full_scale_N_m"] if axis == "yaw" else ax["full_scale_N"]
    thr = ax.get("thrusters", {})
    return fraction * fs * 0.5 * (thruster_map(thr, c) - thruster_map(thr, -c))


def _warned(out_dir: Path, report: dict[str, Any]) -> bool:
    texts = [str(n) for n in report.get("notes", [])]
    for rec in out_dir.glob("*.record.json"):
        texts += [str(n) for n in json.loads(rec.read_text()).get("notes", [])]
    return any(w in t.lower() for t in texts for w in DRIFT_WORDS)


@contextmanager
def _simulator(command: list[str]) -> Iterator[str | None]:
    """A simulator subprocess of this checkout for the ``with`` block: its UDP address, None if it did not start."""
    sim = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT)  # fmt: skip
    try:
        ready = sim.stdout.readline().strip() if sim.stdout is not None else ""
        yield ready.split("udp:", 1)[1] if ready.startswith("READY udp:") else None
    finally:
        sim.terminate()
        with suppress(subprocess.TimeoutExpired):
            sim.wait(timeout=5)
        sim.kill()  # a no-op once it has exited


def analysis_time_s(out_dir: Path, profile: str, code_root: Path, timeout_s: float = 1800.0
                    ) -> tuple[float | None, float | None]:  # fmt: skip
    """(wall, CPU) seconds of ``selfosc-mav analyze`` on the run's records: what the user waits for after the relay.

    The tune itself interleaves the analysis with the lock-stepped experiments, so its own wall time mixes both;
    the offline re-analysis of the same records is the analysis alone (same code, same records). CPU seconds
    (user + system of the child) are the figure that does not depend on how loaded the machine is.
    """
    records = sorted(out_dir.glob("*.record.json"))
    if not records:
        return None, None
    started = time.monotonic()
    child = subprocess.Popen([sys.executable, "-m", "selfosc_mav", "--profile", profile, "analyze", *map(str, records)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=code_root,
                             env={**os.environ, "PYTHONPATH": str(code_root)})  # fmt: skip
    deadline = started + timeout_s
    while True:
        pid, _status, usage = os.wait4(child.pid, os.WNOHANG)
        if pid == child.pid:
            child.returncode = 0  # reaped here: keep Popen from waiting again
            return time.monotonic() - started, usage.ru_utime + usage.ru_stime
        if time.monotonic() > deadline:
            child.kill()
            child.wait()
            return None, None
        time.sleep(0.2)


def run(case: DriftCase, code_root: Path, timeout_s: float = 1800.0, keep: Path | None = None) -> dict[str, Any]:
    """One simulator (this checkout) with the current, one tune by the companion in ``code_root``.

    ``keep``: a folder under which the run's files (records, report) stay, one sub-folder per case and code.
    """
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"selfosc-drift-{case.label}-{Path(code_root).name}-", dir=keep))
    sim_data = tomllib.loads((ROOT / "params" / "sim" / f"{case.profile}.toml").read_text())
    amp = current_amplitude(sim_data, case.axis, relay_amplitude(case.profile, case.axis), case.fraction)
    profile_path = tmp / "sim.toml"
    profile_path.write_text(_dump_toml(sim_data) + "\n")
    option = "--current-amplitude" if case.axis == "yaw" else "--current-heave-amplitude"
    row: dict[str, Any] = {"case": case, "root": str(code_root), "current": amp}
    sim_cmd = [sys.executable, "-m", "sim", "--profile", str(profile_path), "--listen", "127.0.0.1:0", "--lockstep",
               "--speedup", "20", "--seed", str(case.seed), "--params-file", str(tmp / "sim.parm"), option, str(amp),
               "--current-period", str(case.period_s)]  # fmt: skip
    with _simulator(sim_cmd) as address:
        if address is None:
            row["error"] = f"simulator did not start (files in {tmp})"
            return row
        report_path = tmp / "report.json"
        command = "tune-yaw" if case.axis == "yaw" else "tune-depth"
        started = time.monotonic()
        try:
            done = subprocess.run(
                [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{address}", "--profile", case.profile,
                 command, "--arm", "--quiet", "--out", str(tmp / "out"), "--json", str(report_path)],
                capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(code_root)}, cwd=code_root,
                timeout=timeout_s, check=False,
            )  # fmt: skip
        except subprocess.TimeoutExpired:
            row["error"] = f"timeout after {timeout_s:.0f} s (files in {tmp})"
            return row
        row["wall_s"] = time.monotonic() - started
        if keep is not None:  # what the user saw, for reading the run afterwards
            (tmp / "tune.stderr").write_text(done.stderr)
            (tmp / "tune.stdout").write_text(done.stdout)
    row["dir"] = str(tmp)
    if not report_path.exists():
        ends = [f"{d.get('outcome')}/{d.get('abort_reason')}"
                for d in (json.loads(f.read_text()) for f in sorted((tmp / "out").glob("*.record.json")))]
        row["error"] = (f"exit {done.returncode}: {done.stderr.strip().splitlines()[-1:]}; records "
                        f"{', '.join(ends) or 'none'} (files in {tmp})")  # fmt: skip
        return row
    report = json.loads(report_path.read_text())
    primary = report["experiments"][report["primary_experiment"]]
    bench_case = Case(case.profile, case.axis, 0.0, 0, 0.0, "on", case.seed)
    # a non-linear thruster map puts the estimates in its force units (accuracy.evaluate): the truth in those too
    in_force = mapped(report.get("actuator"))
    true = truth_force_units(bench_case, sim_data) if in_force else truth(bench_case, sim_data,
                                                                          primary["relay_amplitude"])  # fmt: skip
    est = report["identified"]
    row.update(
        alpha=est["alpha"] / true["alpha"] - 1.0,
        drag=drag_error(est, true, primary["amplitude"] * primary["frequency_rad_s"]),
        delay_ms=1000.0 * (primary.get("delay_transport_s") or 0.0),
        stops=",".join(str(e.get("stop_reason")) for e in report["experiments"]),
        vehicle_s=sum(e["duration_s"] for e in report["experiments"]),
        warned=_warned(tmp / "out", report),
        estimator=report.get("estimator"),
        exit=done.returncode,
    )
    row["analysis_s"], row["analysis_cpu_s"] = analysis_time_s(tmp / "out", case.profile, code_root)
    if keep is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return row


def _num(v: float | None) -> str:
    return "—" if v is None else f"{v:.1f}"


def _pct(v: float | None) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:+.1f}%"


def table(rows: list[dict[str, Any]]) -> str:
    head = "| case | code | α | drag | τ ms | stops | relay s | warned | estimator | exit | analysis wall s | CPU s |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        c: DriftCase = r["case"]
        code = "this" if Path(r["root"]) == ROOT else Path(r["root"]).name
        if "error" in r:
            lines.append(f"| {c.label} | {code} | error: {r['error']} | | | | | | | | | |")
            continue
        lines.append(
            f"| {c.label} | {code} | {_pct(r['alpha'])} | {100 * r['drag']:.1f}% | {r['delay_ms']:.0f} | "
            f"{r['stops']} | {r['vehicle_s']:.1f} | {'yes' if r['warned'] else 'no'} | {r['estimator']} | "
            f"{r['exit']} | {_num(r['analysis_s'])} | {_num(r['analysis_cpu_s'])} |"
        )
    ours = [r for r in rows if "error" not in r and Path(r["root"]) == ROOT]
    if ours:
        worst = max(abs(r["alpha"]) for r in ours)
        unwarned_bad = [r for r in ours if abs(r["alpha"]) > 0.10 and not r["warned"]]
        lines.append("")
        lines.append(
            f"Target (α within 10 %, or a warning): worst |α| {100 * worst:.1f}% over {len(ours)} runs; "
            f"{len(unwarned_bad)} run(s) beyond 10 % without a warning ({'met' if not unwarned_bad else 'NOT met'})"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--profiles", nargs="+", choices=PROFILES, default=list(PROFILES))
    p.add_argument("--axes", nargs="+", choices=("yaw", "heave"), default=["yaw", "heave"])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--fraction", type=float, default=0.3, help="current amplitude / relay force (0.3)")
    p.add_argument("--period", type=float, default=45.0, help="current period [s] (45)")
    p.add_argument("--compare-root", type=Path, default=None, help="another checkout run as 'without'")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    p.add_argument("--keep", type=Path, default=None, help="keep each run's records and report under this folder")
    args = p.parse_args(argv)
    roots = [ROOT] + ([args.compare_root.resolve()] if args.compare_root else [])
    cases = [DriftCase(prof, axis, seed, args.fraction, args.period)
             for prof in args.profiles for axis in args.axes for seed in range(1, args.seeds + 1)]  # fmt: skip
    jobs = [(case, root) for case in cases for root in roots]
    print(f"{len(jobs)} runs, {args.jobs} in parallel", file=sys.stderr, flush=True)
    started = time.monotonic()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(lambda j: run(*j, keep=args.keep), jobs))
    print(table(rows))
    print(f"\n{len(jobs)} runs in {time.monotonic() - started:.0f} s wall")
    if args.json is not None:
        args.json.write_text(json.dumps([{**r, "case": r["case"].__dict__} for r in rows], indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
