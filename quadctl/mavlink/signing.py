"""MAVLink 2 signing: key files and pymavlink set-up.

A key is 32 bytes, stored raw or as 64 hex digits. The file must not be readable by
group or others: a leaked key lets anyone command the motors, so we refuse to start
rather than warn.
"""

from __future__ import annotations

import stat
import time
from pathlib import Path
from typing import Any

# 10 µs units since 2015-01-01T00:00:00Z (MAVLink signing timestamp epoch).
_EPOCH_2015_S = 1420070400


class SigningKeyError(ValueError):
    """The key file is missing, malformed or too widely readable."""


def load_key(path: str | Path) -> bytes:
    p = Path(path)
    try:
        mode = p.stat().st_mode
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{p}: cannot read signing key: {exc.strerror or exc}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(
            f"{p}: signing key is accessible by group or others (mode {stat.S_IMODE(mode):04o}); "
            f"run: chmod 600 {p}"
        )
    text = raw.strip()
    if len(raw) == 32:
        return raw
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise SigningKeyError(
            f"{p}: a signing key is 32 raw bytes or 64 hex digits, got {len(raw)} bytes"
        )
    return key


def signing_timestamp_now() -> int:
    return int((time.time() - _EPOCH_2015_S) * 100_000)


def enable_signing(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = True) -> None:
    """Sign outgoing messages and accept only correctly signed, fresh incoming ones."""
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.timestamp = signing_timestamp_now()
    mav.signing.allow_unsigned_callback = lambda _mav, _msgid: False


def advance_timestamp(mav: Any) -> None:
    """Keep our signing timestamp at least the wall clock.

    pymavlink only adds 1 (10 µs) per message sent, so a long-running link would fall
    behind real time, and a restarted peer rejects a stream more than a minute old.
    """
    now = signing_timestamp_now()
    if mav.signing.timestamp < now:
        mav.signing.timestamp = now
