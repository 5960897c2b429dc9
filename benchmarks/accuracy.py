"""Accuracy benchmark: the full tune (the real CLI over UDP) against the bundled simulator, over a matrix.

For each case a simulator subprocess is started (lock-step, speed-up 20) with the chosen sensor noise,
latency and thrusters, ``selfosc-mav tune-yaw``/``tune-depth --verify`` is run against it, and the report's
estimates are compared with the simulator's truth, read directly from ``params/sim/<profile>.toml`` (the
benchmark may know the truth; the companion may not).

Truth in normalized command units. The companion identifies in units of the normalized command u; the
simulator's force is ``full_scale · f(u)`` with the thruster map f (dead band, linear or quadratic curve,
reverse ratio). A relay only ever commands u = ±C, so over the experiment f(u) = m + K·u exactly, with the
equivalent linearized gain at the relay amplitude K = (f(C) − f(−C)) / (2C) and the offset
m = (f(C) + f(−C)) / 2. The truth the estimates are compared with is therefore
α/(fs·K), k_x/(fs·K), k_xx/(fs·K) and δ_n = (δ − fs·m)/(fs·K). (A thruster lag has no such equivalent: it is
left out of the truth and shows up as error.)

Truth in force units. When the report carries a non-linear thruster map (``actuator``: measured, or declared by
the profile), the companion's estimates are in that map's force units (full forward command = 1), and the
truth is the plant over the full-scale force: α/fs, k_x/fs, k_xx/fs, δ/fs. The describing-function columns are
taken into the same units through the report's map (K and m of the primary experiment's relay levels).

Drag error: the profiles' drag laws differ from the model structure the companion chooses (FALCON has both
k_x and k_xx, eq. 15), so drag is compared as a curve: the RMS over one oscillation (ẋ = X_m ω cos θ, θ
uniform) of d̂(ẋ) − d(ẋ), relative to the RMS of d(ẋ), with d(ẋ) = k_x ẋ + k_xx|ẋ|ẋ. For a single-term truth
and structure this is just the coefficient's relative error.

Columns: DF = the paper's eqs. (3)–(6) as printed; DF+τ = the describing function rotated by the measured
loop delay; refined = the output-error fit of the chosen structure (what the design uses). Duration: periods
from the first relay switch to the end (the longer experiment), vehicle seconds of both relay phases, wall
seconds of the whole CLI run. NISE: normalized integral-square error of the ``--verify`` step against the
model function.

Usage::

    python3 benchmarks/accuracy.py                    # representative subset (~10 min on 2 cores)
    python3 benchmarks/accuracy.py --preset targets   # exactly the cases of the issue's targets
    python3 benchmarks/accuracy.py --preset full      # the whole matrix (hours)
    python3 benchmarks/accuracy.py --profiles falcon --axes yaw --rates 50 --noise 0 --latency 0 \
        --thrusters off --seeds 1 --jobs 2

Never part of the test run.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ("falcon", "videoray", "bluerov2_heavy")
#: noise level index → (heading noise [deg], depth noise [m]) as the issue lists them
NOISE_LEVELS = {0: (0.0, 0.0), 1: (0.2, 0.01), 2: (0.5, 0.03)}
#: noise index of "the profile's own sensors" (``--bundled-sensors``: noise and latency as params/sim/ has them)
BUNDLED = -1
#: "on" thrusters for profiles that have ideal ones: an ESC dead band and a spin-up lag like a T200
THRUSTERS_ON = {"dead_band_us": 25.0, "time_constant_s": 0.1}
THRUSTERS_OFF = {"dead_band_us": 0.0, "curve": "linear", "reverse_ratio": 1.0, "time_constant_s": 0.0}


@dataclass(frozen=True)
class Case:
    profile: str
    axis: str  # "yaw" or "heave"
    rate_hz: float
    noise: int
    latency_s: float
    thrusters: str  # "on" or "off"
    seed: int
    latency_at: str = "sensor"
    """Where the loop latency sits: "sensor" (measurement latency, the simulator's --latency-s: invisible to
    the override echo) or "uplink" (--command-latency-s: the RC override acts that much later, as over a slow
    network; the echo measures it)."""

    @property
    def label(self) -> str:
        where = "" if self.latency_at == "sensor" else "-uplink"
        if self.noise == BUNDLED:
            return f"{self.profile}-{self.axis}-{self.rate_hz:g}Hz-bundled-thr{self.thrusters}-s{self.seed}"
        return (f"{self.profile}-{self.axis}-{self.rate_hz:g}Hz-n{self.noise}-{1000 * self.latency_s:g}ms{where}-"
                f"thr{self.thrusters}-s{self.seed}")


# -- the simulator's truth ------------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    raise TypeError(f"cannot write {v!r} to TOML")


def _dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            lines.append(f"\n[{name}]")
            lines.append(_dump_toml(v, prefix=f"{name}."))
    return "\n".join(lines)


def sim_profile(case: Case) -> dict[str, Any]:
    """The profile as the simulator will run it (thrusters switched on/off as the case says)."""
    data = tomllib.loads((ROOT / "params" / "sim" / f"{case.profile}.toml").read_text())
    for axis in ("yaw", "heave"):
        thr = dict(data[axis].get("thrusters", {}))
        realistic = bool(thr) and (thr.get("dead_band_us", 0) or thr.get("time_constant_s", 0)
                                   or thr.get("curve", "linear") != "linear")
        if case.thrusters == "off":
            thr = dict(THRUSTERS_OFF)
        elif not realistic:
            thr.update(THRUSTERS_ON)
        data[axis]["thrusters"] = thr
    return data


def thruster_map(thr: dict[str, Any], u: float) -> float:
    """The simulator's static thruster map f(u) (sim/physics.py Thruster.static), re-implemented."""
    u = max(-1.0, min(1.0, u))
    dead = float(thr.get("dead_band_us", 0.0)) / 400.0
    if dead > 0.0 and -dead <= u <= dead:
        return 0.0
    f = u * abs(u) if thr.get("curve", "linear") == "quadratic" else u
    return f * float(thr.get("reverse_ratio", 1.0)) if f < 0.0 else f


def _plant(case: Case, profile: dict[str, Any]) -> tuple[float, float, float, float, float]:
    """α, k_lin, k_quad, δ and the full scale of the simulated axis, in SI units."""
    ax = profile[case.axis]
    if case.axis == "yaw":
        alpha = ax["inertia_kg_m2"] + ax.get("added_inertia_kg_m2", 0.0)
        k_lin, k_quad = ax.get("k_r_N_m_s_per_rad", 0.0), ax.get("k_rr_N_m_s2_per_rad2", 0.0)
        return alpha, k_lin, k_quad, ax.get("bias_N_m", 0.0), ax["full_scale_N_m"]
    alpha = ax["mass_kg"] + ax.get("added_mass_kg", 0.0)
    k_lin, k_quad = ax.get("k_w_N_s_per_m", 0.0), ax.get("k_ww_N_s2_per_m2", 0.0)
    return alpha, k_lin, k_quad, ax.get("bias_N", 0.0), ax["full_scale_N"]


def truth(case: Case, profile: dict[str, Any], relay_amplitude: float) -> dict[str, float]:
    """True α, k_lin, k_quad, δ in normalized command units at relay amplitude C (see module docstring)."""
    thr = profile[case.axis].get("thrusters", {})
    alpha, k_lin, k_quad, delta, fs = _plant(case, profile)
    c = relay_amplitude
    gain = (thruster_map(thr, c) - thruster_map(thr, -c)) / (2.0 * c)
    offset = 0.5 * (thruster_map(thr, c) + thruster_map(thr, -c))
    g = fs * gain
    return {"alpha": alpha / g, "k_lin": k_lin / g, "k_quad": k_quad / g, "delta": (delta - fs * offset) / g,
            "lag_s": float(thr.get("time_constant_s", 0.0))}


def truth_force_units(case: Case, profile: dict[str, Any]) -> dict[str, float]:
    """True α, k_lin, k_quad, δ in a thruster map's force units: the plant over the full-scale force."""
    alpha, k_lin, k_quad, delta, fs = _plant(case, profile)
    return {"alpha": alpha / fs, "k_lin": k_lin / fs, "k_quad": k_quad / fs, "delta": delta / fs,
            "lag_s": float(profile[case.axis].get("thrusters", {}).get("time_constant_s", 0.0))}


def _force_units(est: dict[str, float], actuator: dict[str, Any], primary: dict[str, Any]) -> dict[str, float]:
    """Command-unit estimates of the primary experiment in the report's thruster map's force units."""
    from selfosc_mav.ident.actuator import ThrusterMap

    thrusters = ThrusterMap.model_validate(actuator)
    c = primary["relay_amplitude"]
    a, kl, kq, d = thrusters.to_force_units(est["alpha"], est["k_lin"], est["k_quad"], est["delta"], -c, c)
    return {"alpha": a, "k_lin": kl, "k_quad": kq, "delta": d}


def mapped(actuator: dict[str, Any] | None) -> bool:
    """Whether the report's estimates are in a thruster map's force units (a non-linear map)."""
    if not actuator:
        return False
    return not (actuator.get("dead_band", 0.0) == 0.0 and actuator.get("exponent", 1.0) == 1.0
                and actuator.get("reverse_ratio", 1.0) == 1.0)


def drag_error(est: dict[str, float], true: dict[str, float], v_amp: float) -> float:
    """Relative RMS error of the drag curve over one oscillation of velocity amplitude v_amp."""
    theta = [2.0 * math.pi * (i + 0.5) / 64 for i in range(64)]
    err = ref = 0.0
    for th in theta:
        v = v_amp * math.cos(th)
        d_true = true["k_lin"] * v + true["k_quad"] * abs(v) * v
        d_est = est["k_lin"] * v + est["k_quad"] * abs(v) * v
        err += (d_est - d_true) ** 2
        ref += d_true**2
    return math.sqrt(err / ref) if ref > 0 else math.inf


def _structure_only(est: dict[str, float], structure: str) -> dict[str, float]:
    """The drag terms a structure uses (DF estimates carry both k̃_x and k̃_xx, each assuming its model)."""
    out = dict(est)
    if structure == "linear":
        out["k_quad"] = 0.0
    elif structure == "nonlinear":
        out["k_lin"] = 0.0
    return out


# -- one run --------------------------------------------------------------------------------------------------


def run_case(case: Case, timeout_s: float = 600.0, keep: bool = False, verify: bool = True,
             companion_profile: str | None = None) -> dict[str, Any]:
    """Start a simulator, run the CLI tune against it, return the measured row.

    The run's folder (records, report, plot) is removed afterwards unless ``keep`` or the run failed; a failed
    run's error names its folder.
    """
    tmp = Path(tempfile.mkdtemp(prefix=f"selfosc-bench-{case.label}-"))
    profile = sim_profile(case)
    profile_path = tmp / f"{case.profile}-bench.toml"
    profile_path.write_text(_dump_toml(profile) + "\n")
    heading_noise, depth_noise = NOISE_LEVELS.get(case.noise, (0.0, 0.0))
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    sim_cmd = [sys.executable, "-m", "sim", "--profile", str(profile_path), "--listen", "127.0.0.1:0",
               "--lockstep", "--speedup", "20", "--seed", str(case.seed), "--params-file", str(tmp / "sim.parm")]
    if case.noise != BUNDLED:  # else the profile's own [sensors]
        sim_cmd += ["--heading-noise-deg", str(heading_noise), "--depth-noise-m", str(depth_noise),
                    "--latency-s" if case.latency_at == "sensor" else "--command-latency-s", str(case.latency_s)]
    sim = subprocess.Popen(sim_cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=ROOT)
    row: dict[str, Any] = {"case": case}
    try:
        assert sim.stdout is not None
        line = sim.stdout.readline().strip()
        if not line.startswith("READY udp:"):
            row["error"] = f"simulator did not start: {line!r}"
            return row
        address = line.split("udp:", 1)[1]
        command = "tune-yaw" if case.axis == "yaw" else "tune-depth"
        report_path = tmp / "report.json"
        cli = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{address}", "--profile",
               companion_profile or case.profile,
               command, "--arm", *(["--verify"] if verify else ["--dry-run"]), "--quiet", "--telemetry-rate",
               str(case.rate_hz), "--out", str(tmp / "out"), "--json", str(report_path)]
        started = time.monotonic()
        done = subprocess.run(cli, capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout_s, check=False)
        row["wall_s"] = time.monotonic() - started
        if not report_path.exists():
            row["error"] = f"exit {done.returncode}: {done.stderr.strip().splitlines()[-1:] or done.stdout[-200:]}"
            return row
        row.update(evaluate(case, profile, json.loads(report_path.read_text())))
        row["exit"] = done.returncode
        return row
    except subprocess.TimeoutExpired:
        row["error"] = "timeout"
        return row
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=5)
        except subprocess.TimeoutExpired:
            sim.kill()
        if "error" in row:
            row["error"] = f"{row['error']} (files in {tmp})"
        elif not keep:
            shutil.rmtree(tmp, ignore_errors=True)


def evaluate(case: Case, profile: dict[str, Any], report: dict[str, Any]) -> dict[str, Any]:
    """Errors of the report's estimates against the truth."""
    primary = report["experiments"][report["primary_experiment"]]
    structure = report["model"]
    actuator = report.get("actuator")
    in_force = mapped(actuator)
    true = truth_force_units(case, profile) if in_force else truth(case, profile, primary["relay_amplitude"])
    v_amp = primary["amplitude"] * primary["frequency_rad_s"]
    out: dict[str, Any] = {"model": structure, "truth": true, "units": "force" if in_force else "command",
                           "exponent": actuator.get("exponent") if actuator else None}
    df, dfd = primary.get("estimates_paper") or primary["estimates"], primary["estimates"]
    if in_force:
        assert actuator is not None
        df, dfd = _force_units(df, actuator, primary), _force_units(dfd, actuator, primary)
    candidates = {
        "df": _structure_only(df, structure),
        "dfd": _structure_only(dfd, structure),
        "ref": report.get("identified_refined") or report["identified"],
    }
    if structure == "affine":
        # the describing function's affine model is the two-experiment solution (model_select.solve_affine),
        # only available from the delay-corrected estimates: both DF columns show it
        candidates["df"] = candidates["dfd"] = report.get("identified_df") or candidates["dfd"]
    for key, est in candidates.items():
        out[f"alpha_{key}"] = est["alpha"] / true["alpha"] - 1.0
        out[f"drag_{key}"] = drag_error(est, true, v_amp)
    out["delay_ms"] = 1000.0 * (primary.get("delay_transport_s") or 0.0)
    echo = primary.get("delay_echo")
    out["echo_ms"] = (1000.0 * echo["lower_s"], 1000.0 * echo["upper_s"]) if echo else None
    exps = report["experiments"]
    out["periods"] = max((e.get("periods_elapsed") or math.nan) for e in exps)
    out["vehicle_s"] = sum(e["duration_s"] for e in exps)
    out["stops"] = ",".join(str(e.get("stop_reason")) for e in exps)
    ver = report.get("verification")
    out["nise"] = ver["nise"] if ver else math.nan
    return out


# -- the matrix -----------------------------------------------------------------------------------------------


def matrix(args: argparse.Namespace) -> list[Case]:
    if args.preset == "targets" and not args.custom:
        cases = [Case(p, a, 50.0, 0, 0.0, "off", 1) for p in PROFILES for a in ("yaw", "heave")]
        cases += [Case(p, a, 20.0, 1, 0.05, "off", s) for p in PROFILES for a in ("yaw", "heave") for s in (1, 2)]
        return cases
    if args.preset == "representative" and not args.custom:
        cases = [Case(p, a, 50.0, 0, 0.0, "off", 1) for p in PROFILES for a in ("yaw", "heave")]
        cases += [Case(p, a, 20.0, 1, 0.05, "off", 1) for p in PROFILES for a in ("yaw", "heave")]
        cases += [Case(p, a, 20.0, 1, 0.05, "on", 1) for p in PROFILES for a in ("yaw", "heave")]
        cases += [Case(p, "yaw", 10.0, 2, 0.15, "on", 1) for p in PROFILES]
        return cases
    noise = [BUNDLED] if args.bundled_sensors else args.noise
    latency = [0.0] if args.bundled_sensors else [v / 1000.0 for v in args.latency]
    return [Case(*c, latency_at=args.latency_at) for c in itertools.product(
        args.profiles, args.axes, args.rates, noise, latency, args.thrusters, range(1, args.seeds + 1))]


def _pct(v: float) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:+.1f}%"


def _abs_pct(v: float) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:.1f}%"


def _num(v: float | None) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.1f}"


def _bracket(v: tuple[float, float] | None) -> str:
    return "—" if v is None else f"{v[0]:.0f}–{v[1]:.0f}"


def _worst(rows: list[dict[str, Any]], key: str, absolute: bool = True) -> float:
    vals = [abs(r[key]) if absolute else r[key] for r in rows if math.isfinite(r[key])]
    return max(vals) if vals else math.nan


def summary(rows: list[dict[str, Any]]) -> str:
    """Worst case per condition (rate, noise, latency, thrusters) over profiles, axes and seeds."""
    groups: dict[tuple[float, int, float, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        c: Case = r["case"]
        groups.setdefault((c.rate_hz, c.noise, c.latency_s, c.latency_at, c.thrusters), []).append(r)
    head = ("| Hz | noise | lat ms | thr | runs | failed | worst α refined | worst drag refined | worst α DF | "
            "worst drag DF | refined better than DF | longest periods | worst NISE | NISE > 5% |")
    lines = ["", "Worst case per condition (over profiles, axes and seeds):", "", head,
             "|" + "|".join("---" for _ in range(head.count("|") - 1)) + "|"]
    for (rate, noise, lat, at, thr), rs in sorted(groups.items()):
        ok = [r for r in rs if "error" not in r]
        better = sum(max(abs(r["alpha_ref"]), r["drag_ref"]) < max(abs(r["alpha_df"]), r["drag_df"]) for r in ok)
        nises = [r["nise"] for r in ok if math.isfinite(r["nise"])]
        where = "" if at == "sensor" else " up"
        lines.append(
            f"| {rate:g} | {noise} | {1000 * lat:g}{where} | {thr} | {len(rs)} | {len(rs) - len(ok)} | "
            f"{_abs_pct(_worst(ok, 'alpha_ref'))} | {_abs_pct(_worst(ok, 'drag_ref'))} | "
            f"{_abs_pct(_worst(ok, 'alpha_df'))} | {_abs_pct(_worst(ok, 'drag_df'))} | {better}/{len(ok)} | "
            f"{_num(_worst(ok, 'periods'))} | {_abs_pct(max(nises) if nises else math.nan)} | "
            f"{sum(n > 0.05 for n in nises)}/{len(nises)} |"
        )
    return "\n".join(lines)


def _units(row: dict[str, Any]) -> str:
    p = row.get("exponent")
    return f"{row['units']} (p {p:g})" if p is not None else str(row["units"])


def markdown(rows: list[dict[str, Any]]) -> str:
    head = ("| profile | axis | Hz | noise | lat ms | thr | seed | model | α DF | α DF+τ | α refined | drag DF | "
            "drag DF+τ | drag refined | units (p) | τ fit ms | echo ms | periods | vehicle s | wall s | NISE | stop |")
    lines = [head, "|" + "|".join("---" for _ in range(head.count("|") - 1)) + "|"]
    for r in rows:
        c: Case = r["case"]
        noise = NOISE_LEVELS.get(c.noise, (math.nan, math.nan))
        noise_txt = "bundled" if c.noise == BUNDLED else (f"{noise[0]:g}°" if c.axis == "yaw" else
                                                           f"{100 * noise[1]:g} cm")
        where = "" if c.latency_at == "sensor" else " up"
        latency_txt = "bundled" if c.noise == BUNDLED else f"{1000 * c.latency_s:g}{where}"
        lead = (f"| {c.profile} | {c.axis} | {c.rate_hz:g} | {noise_txt} | {latency_txt} | "
                f"{c.thrusters} | {c.seed} |")
        if "error" in r:
            lines.append(lead + f" error: {r['error']} |" + " |" * 14)
            continue
        lines.append(
            lead + f" {r['model']} | {_pct(r['alpha_df'])} | {_pct(r['alpha_dfd'])} | {_pct(r['alpha_ref'])} | "
            f"{_abs_pct(r['drag_df'])} | {_abs_pct(r['drag_dfd'])} | {_abs_pct(r['drag_ref'])} | "
            f"{_units(r)} | "
            f"{r['delay_ms']:.1f} | {_bracket(r.get('echo_ms'))} | {r['periods']:.1f} | {r['vehicle_s']:.1f} | "
            f"{r.get('wall_s', math.nan):.1f} | "
            f"{100 * r['nise']:.2f}% | {r['stops']} |"
        )
    return "\n".join(lines)


def targets(rows: list[dict[str, Any]]) -> str:
    """The issue's targets, checked on the rows that match their conditions."""
    ok = [r for r in rows if "error" not in r]
    out = ["", "Targets:"]
    clean = [r for r in ok if r["case"].rate_hz == 50 and r["case"].noise == 0 and r["case"].latency_s == 0
             and r["case"].thrusters == "off"]
    if clean:
        worst = max(max(abs(r["alpha_ref"]), r["drag_ref"]) for r in clean)
        out.append(f"- noise-free 50 Hz, refined α and drag within 1%: worst {100 * worst:.2f}% "
                   f"({'met' if worst <= 0.01 else 'NOT met'}; {len(clean)} runs)")
    noisy = [r for r in ok if r["case"].rate_hz == 20 and r["case"].noise == 1 and r["case"].latency_s == 0.05
             and r["case"].thrusters == "off"]
    if noisy:
        worst = max(max(abs(r["alpha_ref"]), r["drag_ref"]) for r in noisy)
        df_worse = sum(max(abs(r["alpha_df"]), r["drag_df"]) > max(abs(r["alpha_ref"]), r["drag_ref"])
                       for r in noisy)
        out.append(f"- 20 Hz + noise + 50 ms, refined within 5%: worst {100 * worst:.2f}% "
                   f"({'met' if worst <= 0.05 else 'NOT met'}); describing function worse in {df_worse}/{len(noisy)}")
    mapped_rows = [r for r in ok if r["case"].thrusters == "on" and r.get("units") == "force"]
    if mapped_rows:
        worst = max(max(abs(r["alpha_ref"]), r["drag_ref"]) for r in mapped_rows)
        out.append(f"- T200-like thrusters, α and drag in the thruster map's force units within 5%: worst "
                   f"{100 * worst:.2f}% ({'met' if worst <= 0.05 else 'NOT met'}; {len(mapped_rows)} runs)")
    if ok:
        longest = max(r["periods"] for r in ok)
        out.append(f"- done within 8 periods after the first switch: longest {longest:.1f} "
                   f"({'met' if longest <= 8 else 'NOT met'})")
        nises = [r["nise"] for r in ok if math.isfinite(r["nise"])]
        if nises:
            out.append(f"- verification NISE within 5%: worst {100 * max(nises):.2f}% "
                       f"({'met' if max(nises) <= 0.05 else 'NOT met'}; "
                       f"{sum(n > 0.05 for n in nises)}/{len(nises)} runs above)")
    failed = [r for r in rows if "error" in r]
    if failed:
        out.append(f"- {len(failed)} runs failed: " + "; ".join(f"{r['case'].label}: {r['error']}" for r in failed))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--preset", choices=("representative", "targets", "full"), default="representative")
    p.add_argument("--profiles", nargs="+", choices=PROFILES, default=list(PROFILES))
    p.add_argument("--axes", nargs="+", choices=("yaw", "heave"), default=["yaw", "heave"])
    p.add_argument("--rates", nargs="+", type=float, default=[10.0, 20.0, 50.0])
    p.add_argument("--noise", nargs="+", type=int, choices=sorted(NOISE_LEVELS), default=[0, 1, 2],
                   help="0: none; 1: 0.2° heading / 1 cm depth; 2: 0.5° / 3 cm")
    p.add_argument("--latency", nargs="+", type=float, default=[0.0, 50.0, 150.0], help="loop latency [ms]")
    p.add_argument("--latency-at", choices=("sensor", "uplink"), default="sensor",
                   help="where the loop latency sits: sensor (measurement latency, default) or uplink (the RC "
                        "override acts later; the override echo measures it)")
    p.add_argument("--bundled-sensors", action="store_true",
                   help="noise and latency as the simulator profile has them ([sensors]), instead of --noise/--latency")
    p.add_argument("--thrusters", nargs="+", choices=("off", "on"), default=["off", "on"])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--jobs", type=int, default=2, help="simulations run in parallel (2)")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    p.add_argument("--keep-runs", action="store_true", help="keep each run's folder in the temp dir")
    p.add_argument("--companion-profile", default=None,
                   help="the companion's vehicle profile (name or TOML path) instead of the simulated one's, e.g. "
                        "one without the thruster curve, as a user would write it for an unknown vehicle")
    p.add_argument("--no-verify", action="store_true",
                   help="identification only: --dry-run instead of --verify (nothing written, no NISE)")
    args = p.parse_args(argv)
    given = argv if argv is not None else sys.argv[1:]
    args.custom = any(a.startswith(("--profiles", "--axes", "--rates", "--noise", "--latency", "--thrusters",
                                    "--seeds", "--latency-at", "--bundled-sensors")) for a in given)
    if args.preset == "full":
        args.custom = True
    cases = matrix(args)
    print(f"{len(cases)} runs, {args.jobs} in parallel", file=sys.stderr, flush=True)
    started = time.monotonic()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = []
        for row in pool.map(lambda c: run_case(c, keep=args.keep_runs, verify=not args.no_verify,
                                        companion_profile=args.companion_profile), cases):
            rows.append(row)
            print(f"  done {row['case'].label} ({len(rows)}/{len(cases)}, {time.monotonic() - started:.0f} s)",
                  file=sys.stderr, flush=True)
    print(markdown(rows))
    if len(rows) > 12:
        print(summary(rows))
    print(targets(rows))
    print(f"\n{len(cases)} runs in {time.monotonic() - started:.0f} s wall")
    if args.json is not None:
        args.json.write_text(json.dumps([{**r, "case": r["case"].__dict__} for r in rows], indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
