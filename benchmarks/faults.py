"""Fault campaign of issue 10: a lossy, slow link between the companion and the bundled simulator.

Targets (issue 10, "Done when"): 20 % loss with 150 ms ± 30 ms either tunes or aborts cleanly in 10 of 10
seeds, with 0 half-written parameter sets and 0 overrides left active; pilot input on the tuned channel aborts
within 0.5 s.

Per seed and axis: a simulator (``--lockstep --lockstep-window W --speedup S --override-expiry latch``: the
ArduSub behaviour without an RC receiver, where a lost release leaves the last relay value in place) behind a
:class:`tests.support.lossy_proxy.LossyProxy`; the real CLI ``tune-yaw`` / ``tune-depth --arm`` through the
proxy; then, **directly on the simulator** (not through the proxy):

* exit code in {0, 1};
* parameters: every tuned parameter read back and compared with the backup file and the ``*.tuned.parm``:
  ``unchanged`` / ``restored`` (all equal the backup, or untouched when no backup was taken), ``written``
  (all equal the tuned set; clean only with exit 0), else ``MIXED`` (a half-written set);
* override: once RC_OVERRIDE_TIME (3 s) has passed since the CLI exited, RC_CHANNELS shows the tuned channel
  at 1500 (released, or expired at neutral) and, for yaw, the yaw rate has settled (< 0.05 rad/s);

and a pilot scenario (yaw): a second GCS with sysid 255, on its own direct link, sends RC override on ch 4
(1600 µs at 25 Hz) once the relay has run for 2 s; measured from its first datagram: the last RC_CHANNELS
report still showing a relay value (the companion stopped fighting: "yield"), and the CLI's exit, in wall and
vehicle time; the record's abort reason.

Usage::

    python3 benchmarks/faults.py                        # 10 seeds, yaw + depth + pilot, 20 %, 150 ± 30 ms
    python3 benchmarks/faults.py --seeds 2 --jobs 2 --axes yaw --json faults.json
    python3 benchmarks/faults.py --loss 0.1 --latency-ms 50 --jitter-ms 10 --cli-arg=--dialect --cli-arg=ipd

The lock-step window keeps vehicle time at ``--speedup`` × real time over the slow link (sim/README.md,
"Lock-step"): strict lock-step would wait a round trip per frame. The telemetry rate is 50 Hz by default (less
load on a 2-core machine; ``--telemetry-rate profile`` keeps the profile's 200 Hz). Note that 20 % loss puts
the received rate at 80 % of the asked one whatever the rate, exactly the companion's default floor
(``[link] min_rate_fraction = 0.8``): ``--min-rate-fraction F`` runs the CLI with a copy of the vehicle profile
that has another floor.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from sim.testing import SimProcess  # noqa: E402
from tests.support.lossy_proxy import LossyProxy  # noqa: E402

#: Gains a tune may write, per axis and dialect family (IPD_* native, ATC_/PSC_ ArduSub).
FAMILIES = {"yaw": ("IPD_YAW_", "ATC_RAT_YAW_", "ATC_ANG_YAW_P"),
            "depth": ("IPD_Z_", "PSC_POSZ_", "PSC_VELZ_", "PSC_ACCZ_", "PSC_D_")}
CHANNEL = {"yaw": 4, "depth": 3}
RELAY_PWM = {1300, 1700}  # FALCON yaw relay C = 0.5 (docs: tests/integration/test_faults_udp.py)
PILOT_PWM = 1600
RC_OVERRIDE_TIME_S = 3.0  # ArduSub default (sim params: RC_OVERRIDE_TIME)
SETTLED_RAD_S = 0.05


@dataclass
class Row:
    seed: int
    axis: str
    scenario: str  # "tune" or "pilot"
    exit: int | None = None
    wall_s: float = 0.0
    params: str = ""
    override: str = ""
    yaw_rate: float | None = None
    abort_reason: str | None = None
    yield_wall_ms: float | None = None
    yield_vehicle_ms: float | None = None
    exit_wall_ms: float | None = None
    exit_vehicle_ms: float | None = None
    note: str = ""
    proxy: dict[str, Any] = field(default_factory=dict)

    @property
    def clean(self) -> bool:
        """Tuned (exit 0, written set) or aborted cleanly (exit 1, unchanged/restored), override released."""
        params_ok = (self.params == "written" and self.exit == 0) or self.params in ("unchanged", "restored")
        return self.exit in (0, 1) and params_ok and self.override == "released"


class Observer:
    """A raw pymavlink GCS on the simulator's own port (never through the proxy)."""

    def __init__(self, address: str, sysid: int = 254) -> None:
        self.conn: Any = mavutil.mavlink_connection(f"udpout:{address}", source_system=sysid, source_component=191,
                                                    dialect="ardupilotmega")
        self.last_hb = 0.0
        self.heartbeat()

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        self.last_hb = time.monotonic()

    def recv(self, types: str | list[str], timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if time.monotonic() - self.last_hb > 0.5:
                self.heartbeat()
            msg = self.conn.recv_match(type=types, blocking=True, timeout=min(0.1, deadline - time.monotonic()))
            if msg is not None and msg.get_type() != "BAD_DATA":
                return msg
        return None

    def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                msg = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
                if msg is not None and msg.param_id == name:
                    return float(msg.param_value)
        return None

    def param_names(self, timeout_s: float = 5.0) -> list[str]:
        """All parameter names (PARAM_REQUEST_LIST on a loss-free link)."""
        self.conn.mav.param_request_list_send(1, 1)
        names: dict[int, str] = {}
        count = None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and (count is None or len(names) < count):
            msg = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None and msg.param_index != 65535:
                names[msg.param_index] = msg.param_id
                count = msg.param_count
        return list(names.values())

    def set_rate(self, msg_id: int, rate_hz: float) -> None:
        self.conn.mav.command_long_send(1, 1, 511, 0, msg_id, 1e6 / rate_hz, 0, 0, 0, 0, 0)

    def close(self) -> None:
        self.conn.close()


def read_parm(path: Path) -> dict[str, float]:
    values: dict[str, float] = {}
    for line in path.read_text().splitlines():
        parts = line.split("#", 1)[0].split()
        if len(parts) >= 2:
            try:
                values[parts[0]] = float(parts[1].rstrip(","))
            except ValueError:
                continue
    return values


def same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-6)  # float32 on the wire


def classify(current: dict[str, float | None], before: dict[str, float], backup: dict[str, float] | None,
             tuned: dict[str, float] | None) -> str:
    """unchanged / restored / written / MIXED (see the module docstring)."""
    if any(v is None for v in current.values()):
        return "UNREADABLE"
    cur = {k: float(v) for k, v in current.items() if v is not None}
    if all(same(cur[k], before[k]) for k in cur if k in before):
        return "restored" if backup else "unchanged"
    if tuned and all(same(cur[k], tuned[k]) for k in tuned if k in cur) and all(
            same(cur[k], before[k]) for k in cur if k not in tuned and k in before):
        return "written"
    return "MIXED"


class Campaign:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}

    def sim_args(self, seed: int, tmp: Path) -> list[str]:
        a = self.args
        return ["--profile", a.profile, "--lockstep", "--lockstep-window", str(a.window), "--speedup",
                str(a.speedup), "--override-expiry", "latch", "--seed", str(seed), "--params-file",
                str(tmp / "sim.parm")]

    def vehicle_profile(self, tmp: Path) -> str:
        """The CLI's --profile: the bundled name, or a copy with another [link] min_rate_fraction."""
        a = self.args
        if a.min_rate_fraction is None:
            return str(a.profile)
        text = (ROOT / "params" / "vehicles" / f"{a.profile}.toml").read_text()
        text = text.replace("[link]\n", f"[link]\nmin_rate_fraction = {a.min_rate_fraction}\n", 1)
        path = tmp / f"{a.profile}-floor.toml"
        path.write_text(text)
        return str(path)

    def cli(self, address: str, axis: str, out: Path) -> list[str]:
        a = self.args
        profile = self.vehicle_profile(out.parent)
        cmd = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{address}", "--profile", profile,
               "tune-yaw" if axis == "yaw" else "tune-depth", "--arm", "--quiet", "--out", str(out)]
        if a.telemetry_rate != "profile":
            cmd += ["--telemetry-rate", str(a.telemetry_rate)]
        return cmd + list(a.cli_arg)

    def run(self, seed: int, axis: str, scenario: str) -> Row:
        row = Row(seed, axis, scenario)
        a = self.args
        tmp = Path(tempfile.mkdtemp(prefix=f"selfosc-faults-{axis}-{scenario}-{seed}-"))
        out = tmp / "out"
        with SimProcess(self.sim_args(seed, tmp)) as sim, LossyProxy(
                sim.address, loss=a.loss, latency_s=a.latency_ms / 1000, jitter_s=a.jitter_ms / 1000,
                seed=seed) as proxy:
            obs = Observer(sim.address)
            try:
                names = [n for n in obs.param_names() if n.startswith(FAMILIES[axis])]
                before = {n: v for n in names if (v := obs.read_param(n)) is not None}
                started = time.monotonic()
                proc = subprocess.Popen(self.cli(proxy.address, axis, out), stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, env=self.env, cwd=ROOT)
                try:
                    if scenario == "pilot":
                        self._pilot(sim.address, proc, row, started)
                    _, stderr = proc.communicate(timeout=a.timeout_s)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    _, stderr = proc.communicate()
                    row.note = f"timeout after {a.timeout_s:.0f} s"
                exited = time.monotonic()
                row.exit, row.wall_s = proc.returncode, exited - started
                if row.exit not in (0, 1) and not row.note:
                    row.note = (stderr.strip().splitlines() or [""])[-1][:120]
                row.proxy = {"dropped": dict(proxy.counters.dropped), "received": dict(proxy.counters.received)}
                row.abort_reason = _abort_reason(out)
                if scenario == "tune":
                    self._check_override(obs, axis, row, exited)
                else:
                    row.override = "pilot"
                self._check_params(obs, axis, out, names, before, row)
            finally:
                obs.close()
        if not a.keep and row.clean:
            subprocess.run(["rm", "-rf", str(tmp)], check=False)
        elif not row.clean:
            row.note = (row.note + f" (files in {tmp})").strip()
        return row

    def _check_params(self, obs: Observer, axis: str, out: Path, names: list[str], before: dict[str, float],
                      row: Row) -> None:
        backups = sorted(out.glob("backup-*.parm"))
        tuned_files = sorted(out.glob("*.tuned.parm"))
        backup = read_parm(backups[-1]) if backups else None
        tuned = read_parm(tuned_files[-1]) if tuned_files else None
        check = sorted(set(names) | set(backup or {}) | set(tuned or {}))
        current = {n: obs.read_param(n) for n in check}
        base = {**before, **(backup or {})}
        row.params = classify(current, base, backup, tuned)

    def _check_override(self, obs: Observer, axis: str, row: Row, exited: float) -> None:
        """After RC_OVERRIDE_TIME, the channel reads 1500 and the yaw rate settled. The observer takes the GCS
        sysid so that the simulator's GCS failsafe (5 s) does not disarm and hide a latched override."""
        obs.conn.mav.srcSystem = 255
        obs.heartbeat()
        obs.set_rate(65, 10)
        obs.set_rate(30, 10)
        while time.monotonic() < exited + RC_OVERRIDE_TIME_S + 0.5:
            obs.recv(["RC_CHANNELS", "ATTITUDE"], 0.2)
        values: list[int] = []
        rates: list[float] = []
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            m = obs.recv(["RC_CHANNELS", "ATTITUDE"], 0.5)
            if m is None:
                continue
            if m.get_type() == "RC_CHANNELS":
                values.append(getattr(m, f"chan{CHANNEL[axis]}_raw"))
            else:
                rates.append(abs(m.yawspeed))
        row.yaw_rate = max(rates) if rates else None
        turning = axis == "yaw" and (row.yaw_rate is None or row.yaw_rate >= SETTLED_RAD_S)
        if values and all(v == 1500 for v in values) and not turning:
            row.override = "released"
        else:
            row.override = f"ACTIVE {sorted(set(values))}" + (" turning" if turning else "")

    def _pilot(self, address: str, proc: subprocess.Popen[str], row: Row, started: float) -> None:
        """Wait for 2 s of relay, then move the yaw stick (RC override ch 4) until the CLI exits."""
        pilot = Observer(address, sysid=255)
        try:
            relay_since: float | None = None
            vehicle_ms = 0
            while proc.poll() is None and time.monotonic() - started < self.args.timeout_s:
                m = pilot.recv("RC_CHANNELS", 0.5)
                if m is None:
                    continue
                vehicle_ms = m.time_boot_ms
                if m.chan4_raw in RELAY_PWM:
                    relay_since = relay_since or time.monotonic()
                    if time.monotonic() - relay_since >= 2.0:
                        break
            if proc.poll() is not None:
                row.note = "the CLI ended before the relay ran 2 s"
                return
            first_wall, first_vehicle = time.monotonic(), vehicle_ms
            samples: list[tuple[float, int, int]] = []
            next_send = first_wall
            while proc.poll() is None and time.monotonic() - first_wall < self.args.timeout_s:
                if time.monotonic() >= next_send:
                    values = [65535] * 18
                    values[3] = PILOT_PWM
                    pilot.conn.mav.rc_channels_override_send(1, 1, *values)
                    next_send += 0.04
                m = pilot.recv("RC_CHANNELS", 0.02)
                if m is not None:
                    samples.append((time.monotonic(), m.time_boot_ms, m.chan4_raw))
            exit_wall = time.monotonic()
            last_relay = [s for s in samples if s[2] in RELAY_PWM]
            if last_relay:
                row.yield_wall_ms = (last_relay[-1][0] - first_wall) * 1000
                row.yield_vehicle_ms = float(last_relay[-1][1] - first_vehicle)
            else:
                row.yield_wall_ms = row.yield_vehicle_ms = 0.0
            row.exit_wall_ms = (exit_wall - first_wall) * 1000
            row.exit_vehicle_ms = float((samples[-1][1] if samples else vehicle_ms) - first_vehicle)
            # the pilot centres the stick and lets go
            values = [65535] * 18
            values[3] = 1500
            pilot.conn.mav.rc_channels_override_send(1, 1, *values)
        finally:
            pilot.close()


def _abort_reason(out: Path) -> str | None:
    for path in sorted(out.glob("*.record.json"), reverse=True):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if data.get("abort_reason"):
            return str(data["abort_reason"])
    return None


def _fmt(v: float | None, spec: str = ".0f") -> str:
    return "—" if v is None else format(v, spec)


def table(rows: list[Row]) -> str:
    lines = ["| seed | axis | scenario | exit | wall s | parameters | override | max yaw rate rad/s | abort | "
             "yield ms wall/vehicle | exit ms wall/vehicle | lost up/down | note |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r.seed, r.scenario, r.axis)):
        lost = f"{r.proxy.get('dropped', {}).get('up', 0)}/{r.proxy.get('dropped', {}).get('down', 0)}"
        lines.append(f"| {r.seed} | {r.axis} | {r.scenario} | {r.exit} | {r.wall_s:.1f} | {r.params} | {r.override} "
                     f"| {_fmt(r.yaw_rate, '.3f')} | {r.abort_reason or '—'} | {_fmt(r.yield_wall_ms)}/"
                     f"{_fmt(r.yield_vehicle_ms)} | {_fmt(r.exit_wall_ms)}/{_fmt(r.exit_vehicle_ms)} | {lost} "
                     f"| {r.note} |")
    return "\n".join(lines)


def targets(rows: list[Row], args: argparse.Namespace) -> str:
    tune = [r for r in rows if r.scenario == "tune"]
    seeds = sorted({r.seed for r in tune})
    clean_seeds = [s for s in seeds if all(r.clean for r in tune if r.seed == s)]
    mixed = sum(r.params == "MIXED" for r in rows)
    active = sum(r.override.startswith("ACTIVE") for r in tune)
    pilot = [r for r in rows if r.scenario == "pilot"]
    in_time = [r for r in pilot if r.yield_wall_ms is not None and r.yield_wall_ms <= 500
               and r.abort_reason == "pilot" and r.exit in (0, 1) and r.params in ("unchanged", "restored")]

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    link = f"{args.loss:.0%} loss with {args.latency_ms:.0f} ms ± {args.jitter_ms:.0f} ms"
    out = [f"- {link} tunes or aborts cleanly in {len(clean_seeds)} of {len(seeds)} seeds: "
           f"{verdict(bool(seeds) and len(clean_seeds) == len(seeds))}",
           f"- half-written parameter sets: {mixed}: {verdict(mixed == 0)}",
           f"- overrides left active: {active}: {verdict(active == 0)}"]
    if pilot:
        worst = max((r.yield_wall_ms for r in pilot if r.yield_wall_ms is not None), default=None)
        out.append(f"- pilot input on the tuned channel aborts within 0.5 s (reason 'pilot', nothing written) in "
                   f"{len(in_time)} of {len(pilot)} runs, slowest yield {_fmt(worst)} ms: "
                   f"{verdict(len(in_time) == len(pilot))}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Issue 10 fault campaign against the bundled simulator.")
    ap.add_argument("--seeds", type=int, default=10, help="number of seeds (0 .. N-1; default 10)")
    ap.add_argument("--seed-base", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--loss", type=float, default=0.2, help="loss probability each way (default 0.2)")
    ap.add_argument("--latency-ms", type=float, default=150.0, help="one-way latency [ms] (default 150)")
    ap.add_argument("--jitter-ms", type=float, default=30.0, help="uniform jitter half-width [ms] (default 30)")
    ap.add_argument("--axes", default="yaw,depth", help="comma-separated: yaw, depth (default both)")
    ap.add_argument("--no-pilot", action="store_true", help="skip the pilot scenario")
    ap.add_argument("--jobs", type=int, default=1, help="runs in parallel (default 1; each is 3 processes)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    ap.add_argument("--profile", default="falcon", help="vehicle and simulator profile (default falcon)")
    ap.add_argument("--telemetry-rate", default="50", help="CLI --telemetry-rate [Hz] or 'profile' (default 50)")
    ap.add_argument("--min-rate-fraction", type=float, default=None,
                    help="run the CLI with a copy of the vehicle profile with this telemetry-rate floor")
    ap.add_argument("--speedup", type=float, default=1.0, help="simulator --speedup (default 1: the real link)")
    ap.add_argument("--window", type=int, default=256, help="simulator --lockstep-window (default 256)")
    ap.add_argument("--timeout-s", type=float, default=600.0, help="per CLI run (default 600)")
    ap.add_argument("--cli-arg", action="append", default=[], help="extra CLI argument (repeat)")
    ap.add_argument("--keep", action="store_true", help="keep the run folders of clean runs too")
    args = ap.parse_args(argv)
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    if not axes or any(a not in CHANNEL for a in axes):
        ap.error(f"--axes: expected yaw and/or depth, got {args.axes!r}")
    if not 0 <= args.loss < 1 or args.latency_ms < 0 or not 0 <= args.jitter_ms <= args.latency_ms:
        ap.error("need 0 <= --loss < 1 and 0 <= --jitter-ms <= --latency-ms")
    if args.telemetry_rate != "profile":
        float(args.telemetry_rate)
    seeds = range(args.seed_base, args.seed_base + args.seeds)
    runs = [(s, axis, "tune") for s in seeds for axis in axes]
    if not args.no_pilot and "yaw" in axes:
        runs += [(s, "yaw", "pilot") for s in seeds]
    campaign = Campaign(args)
    print(f"# fault campaign: {args.loss:.0%} loss, {args.latency_ms:.0f} ± {args.jitter_ms:.0f} ms each way, "
          f"profile {args.profile}, telemetry {args.telemetry_rate} Hz, speedup {args.speedup}, window "
          f"{args.window}, {len(runs)} runs, {args.jobs} job(s)", flush=True)
    t0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(lambda r: campaign.run(*r), runs))
    print()
    print(table(rows))
    print()
    print(targets(rows, args))
    print(f"\n({time.monotonic() - t0:.0f} s)")
    if args.json is not None:
        args.json.write_text(json.dumps([asdict(r) | {"clean": r.clean} for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
