"""The MAVLink 2 signing key: where it comes from, never where it goes.

A key is 32 secret bytes shared by the vehicle and every ground station allowed to command it (MAVLink spec,
"Message signing"). It is read from a file or the environment, **never from the command line** (which other
users can read in the process list) and never logged, printed or written to a report: errors name the file
or the variable, not the content.

Sources, first match wins:

1. ``path`` (e.g. the CLI's ``--signing-key-file``);
2. ``SELFOSC_SIGNING_KEY_FILE``: the path of a key file;
3. ``SELFOSC_SIGNING_KEY``: the key itself.

Setting both environment variables is an error (which one was meant?). The text (file content or variable)
is either 64 hexadecimal digits — the 32 bytes themselves — or a passphrase, turned into the key as MAVProxy's
``signing setup <passphrase>`` does: SHA-256 of the passphrase (MAVProxy mavproxy_signing.py,
passphrase_to_key), so a vehicle set up with MAVProxy and this tool agree. Surrounding whitespace and one
trailing newline are ignored. A key file readable by group or others is accepted with a warning.
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
from collections.abc import Mapping
from pathlib import Path

from selfosc_mav.errors import ConfigError

log = logging.getLogger(__name__)

ENV_KEY = "SELFOSC_SIGNING_KEY"
ENV_KEY_FILE = "SELFOSC_SIGNING_KEY_FILE"
#: A key file larger than this is certainly not a key (and is not read whole).
_MAX_KEY_FILE_BYTES = 4096
_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")


def key_from_text(text: str, source: str) -> bytes:
    """The 32-byte key for ``text``: 64 hex digits as they are, anything else as a passphrase (SHA-256).

    ``source`` names where the text came from, for the error message (the text itself never appears).
    """
    stripped = text.strip()
    if not stripped:
        raise ConfigError(f"MAVLink signing key from {source} is empty")
    if len(stripped) == 64 and set(stripped) <= _HEX_DIGITS:
        return bytes.fromhex(stripped)
    return hashlib.sha256(stripped.encode("utf-8")).digest()


def _read_key_file(path: Path, source: str) -> bytes:
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"MAVLink signing key file {path} ({source}) is not a regular file")
        if info.st_size > _MAX_KEY_FILE_BYTES:
            raise ConfigError(
                f"MAVLink signing key file {path} ({source}) is {info.st_size} bytes: not a key "
                f"(64 hex digits or a passphrase)"
            )
        raw = path.read_bytes()
    except ConfigError:
        raise
    except OSError as exc:
        raise ConfigError(f"cannot read MAVLink signing key file {path} ({source}): {exc.strerror or exc}") from exc
    if info.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning(
            "MAVLink signing key file %s can be read by other users (mode %o): chmod 600 it",
            path,
            stat.S_IMODE(info.st_mode),
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"MAVLink signing key file {path} ({source}) is not text: write 64 hex digits or a passphrase"
        ) from exc
    return key_from_text(text, f"file {path}")


def load_signing_key(path: Path | None, env: Mapping[str, str]) -> bytes | None:
    """The signing key from ``path`` or the environment ``env`` (see the module docstring); None if neither
    gives one (signing off).

    Raises
    ------
    ConfigError
        Unreadable or empty key file, both environment variables set, or an empty key. The message names the
        file or the variable, never the key.
    """
    if path is not None:
        return _read_key_file(Path(path), "given as the key file")
    key_file = env.get(ENV_KEY_FILE)
    key_text = env.get(ENV_KEY)
    if key_file is not None and key_text is not None:
        raise ConfigError(f"both {ENV_KEY_FILE} and {ENV_KEY} are set: set only one")
    if key_file is not None:
        if not key_file.strip():
            raise ConfigError(f"{ENV_KEY_FILE} is set but empty")
        return _read_key_file(Path(os.path.expanduser(key_file.strip())), f"from {ENV_KEY_FILE}")
    if key_text is not None:
        return key_from_text(key_text, f"environment variable {ENV_KEY}")
    return None
