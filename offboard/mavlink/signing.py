"""MAVLink 2 signing: the key file and a codec that checks signatures as the
C library does (layer 2, no sockets)."""
from __future__ import annotations

import hashlib
import hmac
import os
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from .transports import LinkError

# 2015-01-01T00:00:00Z, the MAVLink signing epoch
SIGNING_EPOCH_S = 1420070400
# unsigned messages a signing endpoint still accepts (what a radio injects)
UNSIGNED_OK = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})


# ---------------------------------------------------------------------------
# signing

class SigningMAVLink(mavlink2.MAVLink):
    """pymavlink's codec with the signature checked the way the C library
    (mavlink_signing.h) does it: the 48-bit signature first, and only a
    frame that carries the key may move a stream's timestamp or ours.
    pymavlink records the timestamp before it compares the signature, so one
    forged frame with the peer's link id and timestamp 2^48 - 2 would make
    every later genuine frame "replayed" -- a denial of service without the
    key."""

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
        s = self.signing
        if len(msgbuf) < 13 + 10 or s.secret_key is None:
            return False
        h = hashlib.sha256()
        h.update(s.secret_key)
        h.update(msgbuf[:-6])
        if not hmac.compare_digest(h.digest()[:6], bytes(msgbuf[-6:])):
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = s.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False                      # replayed
        elif timestamp + 6000 * 1000 < s.timestamp:
            return False                          # a new stream more than a minute old
        s.stream_timestamps[stream] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        return True


def load_signing_key(path: str | os.PathLike) -> bytes:
    """A MAVLink 2 secret key: a file of 32 raw bytes or 64 hex digits."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise LinkError(f"signing key {p}: cannot read ({e.strerror})") from None
    txt = raw.strip()
    if len(txt) == 64:
        try:
            return bytes.fromhex(txt.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    if len(raw) == 32:
        return raw
    raise LinkError(f"signing key {p}: expected 32 bytes or 64 hex digits, got {len(raw)} bytes")
