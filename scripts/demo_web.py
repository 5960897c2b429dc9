"""`make demo-web`: start the bundled simulator and `selfosc-mav serve` against it, print the page's URL.

Open the URL in a browser and tune from the page (heading or depth, dry run or not, with the verification
step), watch it, stop it, restore a backup. Ctrl-C (or SIGTERM) ends the service and the simulator, each by its
PID. Everything stays on 127.0.0.1; the runs, reports and backups go to --out (runs/demo-web).
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType

from demo import start_sim, stop  # scripts/demo.py: the same simulator start and PID stop as `make demo`

SERVE_TIMEOUT_S = 30.0
SERVING = re.compile(r"serving on (http://\S+)")


def start_service(address: str, profile: str, out: Path, http: str) -> tuple[subprocess.Popen[str], str]:
    """`selfosc-mav serve` on the simulator; returns the process and the URL its "serving on" line gives."""
    cmd = [sys.executable, "-m", "selfosc_mav", "--connect", f"udpout:{address}", "--profile", profile, "serve",
           "--http", http, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    assert proc.stdout is not None
    deadline = time.monotonic() + SERVE_TIMEOUT_S
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        sys.stdout.write("  service: " + line)
        if match := SERVING.search(line):
            return proc, match.group(1)
    stop(proc)
    raise SystemExit(f"the service did not print 'serving on' within {SERVE_TIMEOUT_S:.0f} s: {' '.join(cmd)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/demo-web"), help="runs, reports, backups")
    parser.add_argument("--profile", default="falcon", help="vehicle profile (sim truth and companion view)")
    parser.add_argument("--speedup", type=float, default=5.0, help="simulator speed-up (vehicle s per wall s)")
    parser.add_argument("--http", default="127.0.0.1:8088", help="address of the page (port 0: any free one)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sim, address = start_sim(args.profile, args.out / "sim-params.parm", args.speedup)
    host_port = address.removeprefix("udp:")
    print(f"simulator ({args.profile}) on {host_port}, PID {sim.pid}")
    service: subprocess.Popen[str] | None = None

    def end(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, end)
    signal.signal(signal.SIGINT, end)  # also when started in the background, where SIGINT comes in ignored
    try:
        service, url = start_service(host_port, args.profile, args.out, args.http)
        print(f"\nopen {url} in a browser (service PID {service.pid}); Ctrl-C ends both\n", flush=True)
        assert service.stdout is not None
        for line in service.stdout:  # the service's log, until it ends or Ctrl-C
            sys.stdout.write("  service: " + line)
        print(f"the service exited with {service.wait()}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nstopping the service and the simulator", file=sys.stderr)
        return 0
    finally:
        if service is not None:
            stop(service)
        stop(sim)


if __name__ == "__main__":
    raise SystemExit(main())
