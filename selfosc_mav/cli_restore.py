"""The restore command: a backup parameter file back to the vehicle it came from, all or nothing, verified.
Registered by :mod:`selfosc_mav.cli_vehicle`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from selfosc_mav.cli_common import EXIT_OK, EXIT_VERDICT, require_connection, signing_key, vehicle
from selfosc_mav.cli_options import RestoreOptions
from selfosc_mav.errors import ConfigError, SelfOscError

# -- restore ---------------------------------------------------------------------------------------------------


_RESTORE_EPILOG = """\
checks, in order, before anything is written: the file (NAME VALUE lines, finite values); its vehicle identity
header against the connected vehicle (system id, MAV_TYPE, autopilot); its dialect (a backup of IPD_* gains
needs a vehicle with IPD_* parameters); that the vehicle has every parameter in it. Then the current values
are read and saved as a new pre-restore backup, and the changed ones are written, each verified by its echo:
if any write fails, every value already changed is put back (all or nothing).

A plain NAME VALUE file without the identity header (not made by selfosc-mav) needs --force.

exit status: 0 restored (or dry run shown), 1 failed (and put back), 2 bad file, other vehicle or dialect, or
a parameter the vehicle does not have (nothing written), 130 interrupted (put back).
"""


def add_restore_command(sub: Any) -> None:
    p = sub.add_parser(
        "restore",
        help="write a backup parameter file back to the vehicle it came from, all or nothing, verified",
        description="Put back the parameter values of a backup made by tune-yaw/-depth (or, with --force, any "
        "NAME VALUE parameter file), each verified by reading it back.",
        epilog=_RESTORE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("backup", type=Path, metavar="BACKUP", help="parameter file (backup-*.parm)")
    p.add_argument("--dry-run", action="store_true",
                   help="show each parameter's value on the vehicle and in the file, write nothing")
    p.add_argument("--force", action="store_true",
                   help="restore a plain parameter file that does not say which vehicle it came from "
                   "(a backup of another vehicle is refused even so)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder of the pre-restore backup (default: the folder of BACKUP)")
    p.add_argument("--param-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to decide whether the vehicle has each parameter, (0, 600] (10)")
    p.set_defaults(handler=_run_restore, needs_vehicle=True, options_model=RestoreOptions)


def _run_restore(args: argparse.Namespace) -> int:
    from selfosc_mav.backup import read_backup, write_backup
    from selfosc_mav.restore import apply_restore, plan_restore

    require_connection(args)
    backup = read_backup(args.backup)
    if backup.identity is None and not args.force:  # known before connecting: refuse before connecting
        raise ConfigError(
            f"backup {args.backup} does not say which vehicle it came from (no selfosc-mav identity header); "
            "pass --force to restore it to this vehicle anyway"
        )
    signing_key(args)
    with vehicle(args) as link:
        plan = plan_restore(link, backup, force=args.force, timeout_s=args.param_timeout)
        print(f"restore {args.backup} to {plan.vehicle.describe()} via {args.connect}", flush=True)
        print(_format_diff(plan.rows))
        changed = plan.changed
        if args.dry_run:
            print(f"dry run: {len(changed)} of {len(plan.rows)} parameters would change; nothing written")
            return EXIT_OK
        if not changed:
            print(f"every parameter of {args.backup} already has its value; nothing written")
            return EXIT_OK
        try:
            before = write_backup(plan.current, args.out or args.backup.parent, plan.vehicle,
                                  dialect=backup.dialect, axis=backup.axis, profile=backup.profile,
                                  made_for=f"restore of {args.backup.name}", prefix="pre-restore")
        except OSError as exc:
            print(f"selfosc-mav restore: error: cannot save the current values before restoring "
                  f"({exc.strerror or exc}: {exc.filename}); nothing written", file=sys.stderr)
            return EXIT_VERDICT
        print(f"current values saved to {before}", flush=True)
        try:
            stored = apply_restore(link, plan)
        except SelfOscError as exc:
            print(f"selfosc-mav restore: error: {exc}", file=sys.stderr)
            print(f"the values before this restore are in {before}", file=sys.stderr)
            return EXIT_VERDICT
    print(f"restored {len(plan.rows)} parameters from {args.backup} ({len(stored)} written, each read back equal; "
          f"{len(plan.rows) - len(stored)} already had their value)")
    return EXIT_OK


def _format_diff(rows: list[Any]) -> str:
    width = max([len("parameter")] + [len(r.name) for r in rows])
    lines = [f"  {'parameter':<{width}}  {'vehicle':>15}  {'file':>15}"]
    for r in rows:
        lines.append(f"  {r.name:<{width}}  {r.current:>15.9g}  {r.target:>15.9g}  "
                     f"{'changed' if r.changed else 'unchanged'}")
    return "\n".join(lines)
