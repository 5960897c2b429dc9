"""How fast the web page's Stop releases the override (issue 14): ``selfosc-mav serve`` against the bundled
simulator (lock-step, real time unless --speedup), a yaw dry run started over HTTP, Stop posted a second into the
relay phase; the time from the POST to the run's ``stopped`` state (which comes after the release the vehicle's
RC_CHANNELS echo confirmed), and what the experiment's record says.

    python benchmarks/service_stop.py             # three runs at speedup 1
    python benchmarks/service_stop.py --runs 5 --speedup 5
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

from selfosc_mav.experiment.record import RunRecord  # noqa: E402
from sim.testing import SimProcess  # noqa: E402
from tests.service.sse import read_events  # noqa: E402

TOKEN = "benchmark"
HEADERS = {"X-Selfosc-Token": TOKEN}


def one_run(client: httpx.Client, out: Path) -> tuple[float, RunRecord]:
    run_id = client.post("/api/runs", json={"axis": "yaw", "options": {"arm": True, "dry_run": True}},
                         headers=HEADERS).json()["id"]
    marks: dict[str, float] = {}

    def on_event(kind: str, data: dict[str, Any]) -> None:
        if kind == "progress" and data["phase"] == "relay" and data["elapsed_s"] > 1.0 and "stop" not in marks:
            marks["stop"] = time.monotonic()
            client.post("/api/runs/current/stop", headers=HEADERS)
        if kind == "state" and data["state"] == "stopped":
            marks["stopped"] = time.monotonic()

    read_events(client, f"/api/runs/{run_id}/events", on_event=on_event)
    records = sorted((out / run_id).glob("*.record.json*"))
    return marks["stopped"] - marks["stop"], RunRecord.load(records[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--speedup", type=float, default=1.0)
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="selfosc-stop-"))
    sim = SimProcess(["--profile", "falcon", "--lockstep", "--speedup", f"{args.speedup:g}"]).start()
    serve = subprocess.Popen(
        [sys.executable, "-m", "selfosc_mav", "serve", "--connect", f"udpout:{sim.address}", "--http", "127.0.0.1:0",
         "--out", str(out), "--profile", "falcon"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env={**os.environ, "SELFOSC_SERVE_TOKEN": TOKEN},
    )  # fmt: skip
    try:
        assert serve.stdout is not None
        match = re.search(r"serving on (http://\S+/)", serve.stdout.readline())
        assert match, "no 'serving on' line"
        with httpx.Client(base_url=match.group(1), timeout=30.0) as client:
            while not client.get("/api/status").json()["link"]["connected"]:
                time.sleep(0.2)
            print("| run | Stop → stopped [s] | record outcome | abort reason | release confirmed |")
            print("|---|---|---|---|---|")
            for number in range(1, args.runs + 1):
                latency, record = one_run(client, out)
                print(f"| {number} | {latency:.3f} | {record.outcome} | {record.abort_reason} | "
                      f"{record.release_confirmed} |", flush=True)
    finally:
        serve.terminate()
        serve.wait(timeout=30.0)
        sim.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
