"""Parameter files in the format MAVProxy (``param load``) and Mission Planner read: one ``NAME VALUE`` a line.

Comments start with ``#``. Mission Planner's comma form ``NAME,VALUE`` is read too.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path

from selfosc_mav.errors import ConfigError
from selfosc_mav.files import read_text

_NAME = re.compile(r"^[A-Z0-9_]{1,16}$")


def format_params(params: Mapping[str, float], header: str = "") -> str:
    """Text of a parameter file; values with up to 9 significant digits (float32 round-trips exactly)."""
    lines = [f"# {line}" for line in header.splitlines()]
    for name in params:
        _check_name(name, "format_params")
    width = max((len(n) for n in params), default=0)
    lines += [f"{name:<{width}} {_fmt(value)}" for name, value in params.items()]
    return "\n".join(lines) + "\n"


def parse_params(text: str, source: str) -> dict[str, float]:
    """Parse parameter-file text; ``source`` names the file in errors (line numbers included)."""
    params: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = re.split(r"[,\s]+", line)
        if len(fields) < 2:
            raise ConfigError(f"{source}:{number}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, value_text = fields[0], fields[1]
        _check_name(name, f"{source}:{number}")
        try:
            value = float(value_text)
        except ValueError:
            raise ConfigError(f"{source}:{number}: value {value_text!r} of {name} is not a number") from None
        if not math.isfinite(value):
            raise ConfigError(f"{source}:{number}: value of {name} is {value_text}, not a finite number")
        if name in params:
            raise ConfigError(f"{source}:{number}: {name} is given twice")
        params[name] = value
    return params


def read_params(path: Path) -> dict[str, float]:
    """Read a parameter file (ConfigError naming the file on any problem)."""
    return parse_params(read_text(path, "parameter file"), str(path))


def _check_name(name: str, where: str) -> None:
    if not _NAME.match(name):
        raise ConfigError(f"{where}: {name!r} is not a MAVLink parameter name (A-Z, 0-9, _; at most 16)")


def _fmt(value: float) -> str:
    if float(value).is_integer() and abs(value) < 1e9:
        return str(int(value))
    return f"{value:.9g}"
