"""``selfosc-sim`` / ``python3 -m sim``: run the bundled ArduSub-style vehicle simulator."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
from pathlib import Path
from types import FrameType

from sim.control import AUTOPILOTS
from sim.endpoint import SimOptions, VehicleEndpoint
from sim.params import ParamStore, defaults_parm_text, param_table
from sim.profile import ProfileError, load_profile
from sim.signing import ENV_KEY, ENV_KEY_FILE, SigningKeyError, load_signing_key

log = logging.getLogger("sim")

DEFAULT_LISTEN = "127.0.0.1:14551"


def _addr(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        value = int(port)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"bad port in {text!r}") from exc
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"bad port in {text!r}")
    return host, value


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="selfosc-sim",
        description="ArduSub-style underwater vehicle simulator (MAVLink 2 over UDP) with the paper's plants.",
    )
    ap.add_argument(
        "--profile",
        default="falcon",
        help="profile name in params/sim/ (falcon, videoray, bluerov2_heavy) or a TOML path",
    )
    ap.add_argument(
        "--listen",
        type=_addr,
        default=None,
        metavar="HOST:PORT",
        help=f"bind here; answer whoever sends to it (default {DEFAULT_LISTEN}; port 0 = any)",
    )
    ap.add_argument(
        "--out",
        type=_addr,
        default=None,
        metavar="HOST:PORT",
        help="also send to a listening GCS here (like a vehicle sending to 14550)",
    )
    ap.add_argument("--speedup", type=float, default=1.0, help="vehicle time per wall time (default 1)")
    ap.add_argument(
        "--lockstep",
        action="store_true",
        help="while an RC override is active, wait for the GCS's override after every frame",
    )
    ap.add_argument(
        "--lockstep-fallback",
        type=float,
        default=0.25,
        metavar="S",
        help="wall seconds to wait for a reply before advancing anyway (default 0.25)",
    )
    ap.add_argument(
        "--lockstep-window",
        type=int,
        default=1,
        metavar="N",
        help="lock-step frames that may be unanswered at once: 1 = strict (default); N > 1 = paced by "
        "--speedup, waiting only when N are unanswered (for lossy or slow links)",
    )
    ap.add_argument(
        "--start-paused",
        action="store_true",
        help="vehicle time stays at 0 until the first RC override arrives (reproducible runs)",
    )
    ap.add_argument("--rate-hz", type=float, default=400.0, help="physics rate, >= 200 (default 400)")
    ap.add_argument("--seed", type=int, default=0, help="seed for noise and current phase")
    ap.add_argument("--heading-noise-deg", type=float, default=None, help="override profile sensors")
    ap.add_argument("--depth-noise-m", type=float, default=None, help="override profile sensors")
    ap.add_argument("--latency-s", type=float, default=None, help="override profile measurement latency")
    ap.add_argument(
        "--command-latency-s",
        type=float,
        default=0.0,
        metavar="S",
        help="uplink delay: an RC override takes effect (and shows in RC_CHANNELS) S vehicle seconds "
        "after it arrives (default 0)",
    )
    ap.add_argument(
        "--current-amplitude",
        type=float,
        default=None,
        metavar="N_M",
        help="slowly varying current: yaw moment amplitude [N·m] (profile [current] yaw_amplitude_N_m)",
    )
    ap.add_argument(
        "--current-heave-amplitude",
        type=float,
        default=None,
        metavar="N",
        help="slowly varying current: heave force amplitude [N] (profile [current] heave_amplitude_N)",
    )
    ap.add_argument("--current-period", type=float, default=None, metavar="S", help="current period [s] (both axes)")
    ap.add_argument(
        "--params-file",
        type=Path,
        default=None,
        help="parameter file (NAME VALUE): loaded at start, rewritten atomically on PARAM_SET",
    )
    ap.add_argument(
        "--autopilot",
        choices=sorted(AUTOPILOTS),
        default="ipd",
        help="hold controller: ipd (native I-PD, IPD_* parameters) or ardusub (ArduSub's ATC_/PSC_ "
        "cascades; no IPD_* parameters, like a stock ArduSub)",
    )
    ap.add_argument(
        "--origin-offset-m",
        type=float,
        default=None,
        metavar="M",
        help="how far the EKF origin lies below home [m]: ALT_HOLD depth targets and LOCAL_POSITION_NED are "
        "origin-relative, relative_alt home-relative, as on ArduSub (default 0.05 with --autopilot ardusub, "
        "0 with ipd)",
    )
    ap.add_argument(
        "--firmware",
        choices=["4.6", "4.7"],
        default="4.6",
        help="ArduSub era: parameter names and units (4.7: MAV_GCS_SYSID, MAV1_*, PSC_D_*; default 4.6)",
    )
    ap.add_argument(
        "--override-expiry",
        choices=["neutral", "latch"],
        default="neutral",
        help="channel value after an override expires (default neutral 1500 µs)",
    )
    ap.add_argument(
        "--signing-key-file",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"MAVLink 2 signing key (64 hex characters, or a passphrase hashed with SHA-256); also "
        f"${ENV_KEY_FILE} or ${ENV_KEY}. With a key, only signed input is accepted (RADIO_STATUS "
        "excepted) and all output is signed",
    )
    ap.add_argument(
        "--signing-key", dest="signing_key_given", nargs="?", const="", default=None, help=argparse.SUPPRESS
    )  # refuse a key on the command line without echoing it
    ap.add_argument("--log-level", default="WARNING", help="logging level on stderr (default WARNING)")
    ap.add_argument("--dump-defaults", action="store_true", help="print the default parameter file and exit")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    if args.dump_defaults:
        sys.stdout.write(defaults_parm_text())
        return 0
    if args.rate_hz < 200.0 or args.speedup <= 0.0 or args.lockstep_fallback <= 0.0:
        print("selfosc-sim: --rate-hz must be >= 200, --speedup and --lockstep-fallback > 0", file=sys.stderr)
        return 2
    if args.signing_key_given is not None:
        print(
            f"selfosc-sim: a signing key is never taken on the command line (it would show in the process "
            f"list); use --signing-key-file PATH, ${ENV_KEY_FILE} or ${ENV_KEY}",
            file=sys.stderr,
        )
        return 2
    if not 1 <= args.lockstep_window <= 100_000:
        print(f"selfosc-sim: --lockstep-window must be in [1, 100000], got {args.lockstep_window}", file=sys.stderr)
        return 2
    try:
        loaded = load_signing_key(args.signing_key_file, os.environ)
    except SigningKeyError as exc:
        print(f"selfosc-sim: {exc}", file=sys.stderr)
        return 2
    if args.origin_offset_m is not None and not abs(args.origin_offset_m) <= 10.0:  # also refuses nan
        print(f"selfosc-sim: --origin-offset-m must be within ±10 m, got {args.origin_offset_m}", file=sys.stderr)
        return 2
    if not 0.0 <= args.command_latency_s <= 2.0:
        print(f"selfosc-sim: --command-latency-s must be in [0, 2] s, got {args.command_latency_s}", file=sys.stderr)
        return 2
    try:
        profile = load_profile(args.profile)
        sensors = profile.sensors.model_copy(
            update={
                k: v
                for k, v in (
                    ("heading_noise_deg", args.heading_noise_deg),
                    ("depth_noise_m", args.depth_noise_m),
                    ("latency_s", args.latency_s),
                )
                if v is not None
            }
        )
        current = profile.current.model_copy(
            update={
                k: v
                for k, v in (
                    ("yaw_amplitude_N_m", args.current_amplitude),
                    ("heave_amplitude_N", args.current_heave_amplitude),
                    ("period_s", args.current_period),
                )
                if v is not None
            }
        )
        profile = profile.model_validate(
            {**profile.model_dump(), "sensors": sensors.model_dump(), "current": current.model_dump()}
        )
    except (ProfileError, ValueError) as exc:
        print(f"selfosc-sim: {exc}", file=sys.stderr)
        return 2
    try:
        params = ParamStore(profile.param_defaults, args.params_file, param_table(args.autopilot, args.firmware))
    except (OSError, KeyError) as exc:
        print(f"selfosc-sim: parameters: {exc}", file=sys.stderr)
        return 2
    for name in params.ignored_from_file:
        log.warning("%s: unknown or non-finite parameter %s ignored", args.params_file, name)
    listen = args.listen or (("127.0.0.1", 0) if args.out else _addr(DEFAULT_LISTEN))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(listen)
    except OSError as exc:
        print(f"selfosc-sim: cannot bind {listen[0]}:{listen[1]}: {exc}", file=sys.stderr)
        return 2
    host, port = sock.getsockname()[:2]
    options = SimOptions(
        rate_hz=args.rate_hz,
        speedup=args.speedup,
        lockstep=args.lockstep,
        lockstep_fallback_s=args.lockstep_fallback,
        seed=args.seed,
        autopilot=args.autopilot,
        override_expiry=args.override_expiry,
        start_paused=args.start_paused,
        firmware=args.firmware,
        command_latency_s=args.command_latency_s,
        origin_offset_m=args.origin_offset_m,
        lockstep_window=args.lockstep_window,
        signing_key=loaded[0] if loaded is not None else None,
    )
    if loaded is not None:
        log.warning("MAVLink 2 signing required (key from %s); unsigned input is dropped", loaded[1])
    vehicle = VehicleEndpoint(profile, params, options, sock, out_addr=args.out)

    def _stop(signum: int, frame: FrameType | None) -> None:
        vehicle.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"READY udp:{host}:{port}", flush=True)
    try:
        vehicle.run()
    finally:
        sock.close()
        counts = dict(sorted(vehicle.state.stats.counts.items()))
        log.warning(
            "stopped at vehicle time %.3f s after %d frames; counters %s",
            vehicle.state.t_us / 1e6,
            vehicle.telemetry.frames,
            counts,
        )
    return 0
