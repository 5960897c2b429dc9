"""Issue 13: the verification step of the I-PD designed from the TRUE plant, with and without the thruster-map
compensation (IPD_<AXIS>_TDZ/_TEXP/_TREV), on the simulator's BlueROV2 Heavy (T200-like thrusters).

    python3 benchmarks/ipd_compensation.py                         # yaw and heave, compensated and not
    python3 benchmarks/ipd_compensation.py --axes yaw --omega0 1 2 --json rows.json
    python3 benchmarks/ipd_compensation.py --omega0 auto --compensation on   # ω0 of design/omega0.py

Per case: a fresh ``python3 -m sim --profile bluerov2_heavy --lockstep --speedup 20 --seed S``, the design of
``tests/support/design_verify.py`` (truth / full scale, the true map), written through the project's gain
transaction and verified by its ``--verify`` step (default step and window). No relay experiment: the design
alone is measured. Target (issue 13): NISE ≤ 5 % on both axes in the ``ipd`` dialect.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from selfosc_mav.axes import Axis, spec  # noqa: E402
from selfosc_mav.design.omega0 import choose_omega0  # noqa: E402
from sim.testing import SimProcess  # noqa: E402
from tests.support.design_verify import BLUEROV2_HEAVY, write_and_verify  # noqa: E402

#: The vehicle profile's ω0 (params/vehicles/bluerov2_heavy.toml).
PROFILE_OMEGA0 = {Axis.YAW: 1.0, Axis.HEAVE: 0.8}
#: The loop delay ``--omega0 auto`` is chosen for: the profile's 20 ms sensor latency + the T200s' 0.1 s lag (what
#: the experiments measure on this vehicle: transport delay + fitted lag).
LOOP_DELAY_S = 0.12


def auto_omega0(axis: Axis) -> float:
    """ω0 chosen by selfosc_mav.design.omega0 for the true plant, the default step and :data:`LOOP_DELAY_S`."""
    m, s = BLUEROV2_HEAVY[axis], spec(axis)
    fs = m.full_scale
    choice = choose_omega0(
        m.alpha / fs,
        m.k_lin / fs,
        m.k_quad / fs,
        m.delta / fs,
        m.structure,
        "bessel",
        s.default_verify_step_si * s.measured_per_step,
        actuator=m.actuator,
        loop_delay_s=LOOP_DELAY_S,
    )
    print(f"{axis}: {choice.reason}")
    return choice.omega0_rad_s


def run_case(axis: Axis, omega0: float, compensate: bool, seed: int, speedup: float = 20.0) -> dict[str, object]:
    design = BLUEROV2_HEAVY[axis].design(omega0, compensate=compensate)
    started = time.monotonic()
    args = ["--profile", "bluerov2_heavy", "--lockstep", "--speedup", f"{speedup:g}", "--seed", str(seed)]
    with SimProcess(args) as sim:
        verification, notes = write_and_verify(sim.address, axis, design)
    return {"axis": str(axis), "omega0": omega0, "compensated": compensate, "seed": seed, "speedup": speedup,
            "nise": verification.nise, "passed": verification.passed, "wall_s": round(time.monotonic() - started, 1),
            "notes": notes}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--axes", nargs="+", choices=("yaw", "heave"), default=["yaw", "heave"])
    p.add_argument("--omega0", nargs="+", default=None, help="rad/s or auto (default: the profile's)")
    p.add_argument("--compensation", choices=("both", "on", "off"), default="both")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument(
        "--speedup",
        type=float,
        default=20.0,
        help="simulator speed-up (20). The step has no RC override, so lock-step does not hold the "
        "simulator back during it: at 20 the first sample the companion reads after sending the "
        "target is up to ~0.25 s of vehicle time late, and the response seems to lead the model",
    )
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    comps = {"both": (False, True), "on": (True,), "off": (False,)}[args.compensation]
    rows = []
    print(f"{'axis':6} {'omega0':>6} {'comp':>5} {'seed':>4} {'NISE':>8} {'wall s':>7}")
    for name in args.axes:
        axis = Axis(name)
        for given in args.omega0 or [PROFILE_OMEGA0[axis]]:
            omega0 = auto_omega0(axis) if given == "auto" else float(given)
            for compensate in comps:
                for seed in range(args.seeds):
                    row = run_case(axis, omega0, compensate, seed, args.speedup)
                    rows.append(row)
                    print(
                        f"{name:6} {omega0:6.2f} {'on' if compensate else 'off':>5} {seed:4d} "
                        f"{row['nise']:8.2%} {row['wall_s']:7.1f}",
                        flush=True,
                    )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
