"""Command line of selfosc-mav. Only this module prints; the library returns results and raises errors.

Each subcommand is one ``_add_<name>`` function that registers its parser and one ``_run_<name>`` function
that does the work and returns the exit code. Exit codes: 0 success, 1 the command ran but its verdict is
negative (e.g. a design the stability conditions reject), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from selfosc_mav import __version__
from selfosc_mav.cli_common import EXIT_OK, EXIT_USAGE, EXIT_VERDICT, add_connection_arguments
from selfosc_mav.cli_options import DesignOptions
from selfosc_mav.cli_serve import add_serve_command
from selfosc_mav.cli_vehicle import add_vehicle_commands, run_handler

Handler = Callable[[argparse.Namespace], int]


class _ArgumentParser(argparse.ArgumentParser):
    """ArgumentParser whose errors name the program and value, exiting with EXIT_USAGE.

    Abbreviated long options are not accepted: ``--signing-key SECRET`` must not pass as ``--signing-key-file``,
    and a typo must not silently pick some other option.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


# -- design -------------------------------------------------------------------------------------------------

_DESIGN_EPILOG = """\
parameters are in the units of the identification: with the relay output in normalized command units
(RC override, full stick = 1), alpha is in command*s^2/rad (per m for heave), k-lin in command*s/rad,
k-quad in command*s^2/rad^2, delta in command units; with a physical relay output (N, N*m) in those units.

structures: linear (model 1, controller 11/13, condition 23), nonlinear (model 2, controller 12/14,
derivative-channel limit 26/27), affine (model 15; --controller linear -> condition 24, nonlinear -> 28,
affine (default) compensates both drags -> condition 19).

exit status: 0 stable design, 1 design rejected by the stability conditions, 2 bad arguments.

example (paper, FALCON yaw, Table 2 row 1):
  selfosc-mav design --alpha 78.97 --k-lin 298.48 --structure linear --model bessel --omega0 1.5
"""


def _add_design(sub: Any) -> None:
    p = sub.add_parser(
        "design",
        help="I-PD gains and stability verdict from identified parameters (paper eqs. 10-28)",
        description="Design the I-PD controller of the paper's Fig. 3 so that the closed loop follows a "
        "3rd-order model function, and check its stability (paper section 3.3).",
        epilog=_DESIGN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--alpha", type=_finite_float, required=True, help="inertia alpha (eq. 3), > 0")
    p.add_argument("--k-lin", type=_finite_float, default=None, help="linear drag k_x (eq. 4), >= 0")
    p.add_argument("--k-quad", type=_finite_float, default=None, help="quadratic drag k_xx (eq. 5), > 0")
    p.add_argument("--delta", type=_finite_float, default=None, help="bias delta (eq. 6) for the feed-forward")
    p.add_argument("--structure", choices=("linear", "nonlinear", "affine"), required=True,
                   help="model structure assumed")
    p.add_argument("--controller", choices=("linear", "nonlinear", "affine"), default=None,
                   help="controller type on the affine structure (default: same as --structure)")
    p.add_argument("--model", default="bessel", choices=("bessel", "butterworth"),
                   help="model function (default bessel, normalized like MATLAB besself / scipy norm='phase')")
    p.add_argument("--omega0", type=_finite_float, required=True,
                   help="model function frequency [rad/s], in (0, 100]")
    p.add_argument("--p-k", type=_finite_float, default=0.2,
                   help="bound on the drag identification error, in (0, 1) (0.2)")
    p.add_argument("--p-alpha", type=_finite_float, default=0.1,
                   help="bound on the alpha identification error, in [0, 1) (0.1)")
    p.add_argument("--negative-kd", choices=("allow", "clamp", "error"), default="allow",
                   help="if K_D* - k_x < 0: keep it (default), clamp to 0, or fail")
    p.add_argument("--json", action="store_true", help="print the design as JSON")
    p.set_defaults(handler=_run_design, options_model=DesignOptions)


def _format_design(d: Any) -> str:
    lines = [
        f"I-PD design: {d.controller} controller on the {d.structure} model, "
        f"{d.model.kind} model function, omega0 = {d.model.omega0_rad_s:g} rad/s",
        f"  model function  a1 = {d.a1:.6g}  a2 = {d.a2:.6g}  a3 = {d.a3:.6g}",
        f"  KI      = {d.KI:.6g}",
        f"  KP      = {d.KP:.6g}",
        f"  KD      = {d.KD:.6g}",
        f"  KD_star = {d.KD_star:.6g}",
        f"  k_nl    = {d.k_nl:.6g}",
        f"  rate_limit = {'none' if d.rate_limit is None else f'{d.rate_limit:.6g}'}",
        f"  delta_ff = {d.delta_ff:.6g}",
    ]
    s = d.stability
    verdict = "STABLE" if s.stable else "UNSTABLE"
    lines.append(f"stability condition ({s.condition}): {s.statement}")
    lines.append(
        f"condition (20): worst-case alpha~/alpha = {s.condition20_lhs:.4g} "
        f"{'>' if s.condition20_ok else '<='} {s.condition20_rhs:.4g}"
    )
    lines.append(f"verdict: {verdict} (error bounds |p_k| <= {d.bounds.p_k:g}, |p_alpha| <= {d.bounds.p_alpha:g})")
    lines.extend(f"warning: {note}" for note in d.notes)
    return "\n".join(lines)


def _run_design(args: argparse.Namespace) -> int:
    from selfosc_mav.design import ErrorBounds, design_ipd, model_function

    mf = model_function(args.model, args.omega0)
    design = design_ipd(
        args.alpha,
        args.k_lin,
        args.k_quad,
        args.delta,
        args.structure,
        mf,
        ErrorBounds(p_k=args.p_k, p_alpha=args.p_alpha),
        controller=args.controller,
        negative_kd=args.negative_kd,
    )
    if args.json:
        print(json.dumps(design.model_dump(mode="json"), indent=2))
    else:
        print(_format_design(design))
    return EXIT_OK if design.stable else EXIT_VERDICT


# -- entry point --------------------------------------------------------------------------------------------

_SUBCOMMANDS: tuple[Callable[[Any], None], ...] = (_add_design,)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = _ArgumentParser(
        prog="selfosc-mav",
        description="Relay (self-oscillation) identification and I-PD autotuning for underwater vehicles.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    add_connection_arguments(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_ArgumentParser)
    sub.required = True
    for add in _SUBCOMMANDS:
        add(sub)
    add_vehicle_commands(sub)
    add_serve_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (never raises SystemExit itself)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    handler: Handler = args.handler
    return run_handler(handler, args)


if __name__ == "__main__":
    sys.exit(main())
