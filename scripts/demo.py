"""`make demo`: start the bundled simulator, tune yaw and depth against it, say where the results are.

Runs the real command line (`selfosc-mav ... tune-yaw`, `tune-depth`) against the simulator over UDP on
127.0.0.1, exactly as a user would against a vehicle. The simulator is stopped by its PID at the end.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

READY_TIMEOUT_S = 20.0


def start_sim(profile: str, params_file: Path, speedup: float) -> tuple[subprocess.Popen[str], str]:
    cmd = [sys.executable, "-m", "sim", "--profile", profile, "--listen", "127.0.0.1:0", "--lockstep",
           "--speedup", str(speedup), "--params-file", str(params_file)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + READY_TIMEOUT_S
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("READY "):
            return proc, line.split()[1]
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise SystemExit(f"the simulator did not print READY within {READY_TIMEOUT_S:.0f} s: {' '.join(cmd)}")


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="where reports, plots, records go")
    parser.add_argument("--profile", default="falcon", help="vehicle profile (sim truth and companion view)")
    parser.add_argument("--speedup", type=float, default=20.0, help="simulator speed-up outside lock-step")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    proc, address = start_sim(args.profile, args.out / "sim-params.parm", args.speedup)
    host_port = address.removeprefix("udp:")
    print(f"simulator ({args.profile}) serving on {host_port}, PID {proc.pid}")
    code = 0
    try:
        # Depth first: FALCON is 10 N heavy (paper Table 3) and sinks in MANUAL, so it starts the depth run
        # at the profile's 5 m setpoint; the yaw run does not care how deep it has sunk by then.
        for command in ("tune-depth", "tune-yaw"):
            cmd = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{host_port}", "--profile",
                   args.profile, command, "--arm", "--verify", "--out", str(args.out)]
            print("$ " + " ".join(cmd[2:]), flush=True)
            code = subprocess.call(cmd)
            if code != 0:
                print(f"{command} exited with {code}", file=sys.stderr)
                break
    finally:
        stop(proc)
    print(f"\nreports, plots, records and backups are in {args.out.resolve()}:")
    for path in sorted(args.out.iterdir()):
        if path.suffix in (".json", ".png", ".parm") and not path.name.startswith("."):
            print(f"  {path.name}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
