"""MAVLink 2 message signing as ArduPilot does it once a key is set (GCS_Signing.cpp, mavlink_helpers.h).

What the firmware does, and therefore the simulator:

* Incoming: a packet is accepted only if its signature is valid for the secret key **and** its timestamp is
  acceptable for its stream (sysid, compid, link_id): a known stream must increase its timestamp (no replay),
  a new stream is accepted only if its timestamp is at most one minute behind ours, and at most 16 streams are
  kept (``MAVLINK_MAX_SIGNING_STREAMS``; a 17th is rejected). The stream table is shared by all peers, as
  ArduPilot shares it by all channels, to stop cross-link replay. Unsigned (including every MAVLink 1 packet)
  and badly signed packets are dropped, except RADIO_STATUS and RADIO (``accept_list`` in GCS_Signing.cpp:
  3DR radios do not sign). ArduPilot ≤ 4.6 also accepts everything on channel 0 (USB); the simulator's UDP
  port stands for a telemetry port, so it has no such exemption.
* Our timestamp ("signing->timestamp", 10 µs units since 2015-01-01) starts at the wall clock (ArduPilot
  takes it from GPS time), is raised to any accepted incoming timestamp, and goes up by one per packet sent.
* Outgoing: every packet is signed (link id 1, as a vehicle's first telemetry port).

The key (32 bytes) comes from a file or the environment, never from the command line, and is never logged:
hex of 64 characters, or a passphrase turned into a key by SHA-256 (as MAVProxy's ``signing setup``).
"""

from __future__ import annotations

import hashlib
import hmac
import string
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ENV_KEY = "SELFOSC_SIGNING_KEY"
ENV_KEY_FILE = "SELFOSC_SIGNING_KEY_FILE"

#: Offset of the signing epoch (2015-01-01 UTC) from the Unix epoch [s] (GCS_Signing.cpp).
EPOCH_2015 = 1420070400
#: A new stream may be this far behind our timestamp [10 µs] (mavlink_signature_check: 6000·1000 = 60 s).
NEW_STREAM_WINDOW = 6000 * 1000
#: Signing streams the firmware keeps (MAVLINK_MAX_SIGNING_STREAMS).
MAX_STREAMS = 16
#: Accepted unsigned: RADIO_STATUS (109) and RADIO (166) (GCS_Signing.cpp accept_list).
ACCEPT_UNSIGNED = frozenset({109, 166})
SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED
LINK_ID = 1


class SigningKeyError(ValueError):
    """The signing key could not be loaded (the message names the source, never the key)."""


def key_from_text(text: str, source: str) -> bytes:
    """32-byte key from the text of a key file or variable: 64 hex characters, or a passphrase (SHA-256).

    Parameters
    ----------
    text : str
        The content; surrounding whitespace (a trailing newline) is ignored.
    source : str
        Where it came from, for the error message.
    """
    value = text.strip()
    if not value:
        raise SigningKeyError(f"signing key from {source} is empty")
    if len(value) == 64 and all(c in string.hexdigits for c in value):
        return bytes.fromhex(value)
    return hashlib.sha256(value.encode("utf-8")).digest()


def load_signing_key(path: Path | None, env: Mapping[str, str]) -> tuple[bytes, str] | None:
    """The key and a description of its source, or None when no key is configured.

    Order: ``path`` (``--signing-key-file``), else ``$SELFOSC_SIGNING_KEY_FILE``, else ``$SELFOSC_SIGNING_KEY``.
    """
    source: str | None = None
    if path is None and env.get(ENV_KEY_FILE):
        path = Path(env[ENV_KEY_FILE])
        source = f"${ENV_KEY_FILE} ({path})"
    if path is not None:
        source = source or str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
            raise SigningKeyError(f"cannot read the signing key file {source}: {reason}") from None
        return key_from_text(text, source), source
    if env.get(ENV_KEY):
        return key_from_text(env[ENV_KEY], f"${ENV_KEY}"), f"${ENV_KEY}"
    return None


def now_timestamp() -> int:
    """The signing timestamp of the wall clock [10 µs since 2015-01-01]."""
    return max(0, int((time.time() - EPOCH_2015) * 100_000))


@dataclass
class Verifier:
    """Incoming signature and replay checks of ``mavlink_signature_check`` (shared by all peers)."""

    key: bytes
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def check(self, msg: Any, our_timestamp: int) -> tuple[bool, str, int]:
        """Accept ``msg`` (a decoded pymavlink message with ``_msgbuf``)?

        Returns (accepted, reason, timestamp): reason is ``ok``, ``unsigned_ok`` (accept list), ``unsigned``,
        ``bad_signature``, ``replay``, ``old_timestamp`` or ``too_many_streams``; timestamp is the packet's
        (0 if unsigned). The caller raises its own timestamp to an accepted one.
        """
        buf = bytes(msg.get_msgbuf())
        signed = len(buf) > 13 and buf[0] == 0xFD and buf[2] & SIGNED_FLAG
        msg_id = msg.get_msgId()
        if not signed:
            return (True, "unsigned_ok", 0) if msg_id in ACCEPT_UNSIGNED else (False, "unsigned", 0)
        digest = hashlib.sha256(self.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, buf[-6:]):
            return (True, "unsigned_ok", 0) if msg_id in ACCEPT_UNSIGNED else (False, "bad_signature", 0)
        link_id = buf[-13]
        tlow, thigh = struct.unpack("<IH", buf[-12:-6])
        stamp = tlow | (thigh << 32)
        key = (msg.get_srcSystem(), msg.get_srcComponent(), link_id)
        last = self.streams.get(key)
        if last is None:
            if len(self.streams) >= MAX_STREAMS:
                return False, "too_many_streams", stamp
            if stamp + NEW_STREAM_WINDOW < our_timestamp:
                return False, "old_timestamp", stamp
        elif stamp <= last:
            return False, "replay", stamp
        # only a verified packet moves the stream on (a forged one must not lock the real sender out)
        self.streams[key] = stamp
        return True, "ok", stamp


def configure_outgoing(mav: Any, key: bytes) -> None:
    """Sign everything ``mav`` (a pymavlink MAVLink object) sends, link id 1, timestamp from the wall clock."""
    mav.signing.secret_key = key
    mav.signing.link_id = LINK_ID
    mav.signing.timestamp = now_timestamp()
    mav.signing.sign_outgoing = True
