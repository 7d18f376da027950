"""MAVLink links: one small interface over UDP and serial (layer 2, I/O).

URLs, as MAVSDK and pymavlink write them:

``udpin://HOST:PORT``    bind HOST:PORT and answer whoever talks to us (``udp://`` too:
                         MAVSDK's and pymavlink's ``udp`` listens)
``udpout://HOST:PORT``   bind an ephemeral port and send to HOST:PORT
``serial:///dev/ttyACM0:921600`` or ``serial:/dev/ttyACM0:921600``  a serial device
                         (a pseudo-terminal works the same)

A :class:`Transport` moves bytes (``fileno``, ``read``, ``write``); a
:class:`MavlinkEndpoint` puts the MAVLink 2 codec (pymavlink), signing and
counters on top and hands every good message to one callback from the
asyncio loop's reader -- no queue, no task switch on the hot path.  Bad input
(garbage bytes, bad CRC, unsigned or badly signed packets, unknown ids) is
counted in :class:`LinkCounters`, logged (rate-limited) and dropped: a
link never raises for what arrives on it.
"""
from __future__ import annotations

import errno
import hashlib
import hmac
import struct
import logging
import os
import re
import socket
import time
from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from . import frames

log = logging.getLogger("hexa.link")

# 2015-01-01T00:00:00Z, the MAVLink signing epoch
_SIGNING_EPOCH_S = 1420070400
# unsigned messages a signing endpoint still accepts (what a radio injects)
_UNSIGNED_OK = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})


class LinkError(ValueError):
    """Bad link URL, device or key: the message is one line."""


@dataclass(frozen=True)
class LinkSpec:
    kind: str            # "udpin" | "udpout" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 921600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


_HOSTPORT = re.compile(r"^\[?(?P<host>[^\]]*?)\]?:(?P<port>\d+)$")


def parse_url(url: str) -> LinkSpec:
    """Parse a MAVSDK/pymavlink style link URL (see module doc)."""
    if not isinstance(url, str) or not url.strip():
        raise LinkError("link URL: empty")
    u = url.strip()
    scheme, sep, rest = u.partition(":")
    scheme = scheme.lower()
    if not sep:
        raise LinkError(f"link URL {url!r}: expected udpin://HOST:PORT, udpout://HOST:PORT or serial:DEVICE[:BAUD]")
    if scheme == "serial":
        dev = rest[2:] if rest.startswith("//") else rest
        baud = 921600
        m = re.match(r"^(?P<dev>.+?):(?P<baud>\d+)$", dev)
        if m:
            dev, baud = m.group("dev"), int(m.group("baud"))
        elif re.match(r"^/dev/[^:]+:.*$", dev):
            raise LinkError(f"link URL {url!r}: bad baud rate {dev.rpartition(':')[2]!r} (expected a number, e.g. 921600)")
        if not dev:
            raise LinkError(f"link URL {url!r}: no serial device")
        if baud <= 0:
            raise LinkError(f"link URL {url!r}: baud rate must be > 0")
        return LinkSpec("serial", device=dev, baud=baud)
    if scheme in ("udp", "udpin", "udpout"):
        if not rest.startswith("//"):
            # pymavlink style "udpin:HOST:PORT"
            hp = rest
        else:
            hp = rest[2:]
        m = _HOSTPORT.match(hp)
        if not m:
            raise LinkError(f"link URL {url!r}: expected {scheme}://HOST:PORT")
        host, port = m.group("host"), int(m.group("port"))
        if not 0 <= port <= 65535:
            raise LinkError(f"link URL {url!r}: port {port} out of range")
        kind = "udpout" if scheme == "udpout" else "udpin"
        if kind == "udpout" and (not host or port == 0):
            raise LinkError(f"link URL {url!r}: udpout needs a host and a port")
        return LinkSpec(kind, host=host or "0.0.0.0", port=port)
    raise LinkError(f"link URL {url!r}: unknown scheme {scheme!r} (udpin, udpout, udp, serial)")


# ---------------------------------------------------------------------------
# transports: bytes in, bytes out

class Transport:
    """Non-blocking byte pipe with a file descriptor for the event loop."""
    name = "transport"
    datagrams = False     # True: each read() item is one whole datagram (UDP), not a slice of a stream

    def fileno(self) -> int:
        raise NotImplementedError

    def read(self, limit: int | None = None) -> list[bytes]:
        """Everything available now (at most ``limit`` items; possibly
        nothing); never blocks."""
        raise NotImplementedError

    def write(self, data: bytes) -> bool:
        """Queue/send one packet; False when it had to be dropped."""
        raise NotImplementedError

    def attach(self, loop) -> None:
        """Called once with the event loop that serves this transport."""

    def verified(self, data) -> None:
        """``data`` (one read() item) held a verified MAVLink message."""

    def watch_foreign(self, fn) -> None:
        """``fn(addr, nbytes)`` for input dropped because of who sent it."""

    def close(self) -> None:
        pass


class Datagram(bytes):
    """One UDP datagram; ``src`` is the (host, port) it came from, ``stamp_ns``
    when the kernel received it (CLOCK_REALTIME, ns; 0 if unknown)."""
    src = None
    stamp_ns = 0


_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")


class UdpTransport(Transport):
    """UDP, bound to ``bind``; sends to one peer.

    ``learn_remote`` (udpin): like PX4, the first sender of a datagram that
    held a verified MAVLink message (a good CRC, and a good signature on a
    signed link: ``verified``) becomes the peer and stays it; ``remote`` is
    where to send until then (with none given, the last sender is, as
    pymavlink's udpin does: nothing is believed from it).  Without it (udpout) the peer is
    ``remote`` from the start.  Once the peer is known, datagrams from any
    other address are dropped unread and counted (``watch_foreign``): one
    packet from a third local process can neither redirect the output nor
    reach the parser.  No SO_REUSEADDR: no other socket can bind our port
    and read what is sent to us.  ``kernel_stamps``: ask the kernel for each
    datagram's receive time (``Datagram.stamp_ns``, the age of a state when
    the app gets to it); an end that never reads it (the simulated
    autopilot) reads without, a cheaper system call."""

    datagrams = True      # message boundaries are datagram boundaries (the parser resets at each)

    def __init__(self, bind: tuple[str, int], remote: tuple[str, int] | None = None, learn_remote: bool = True,
                 kernel_stamps: bool = True):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, 1 << 20)
            except OSError:
                pass
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise LinkError(f"udp {bind[0]}:{bind[1]}: cannot bind ({e.strerror})") from None
        self.sock.setblocking(False)
        # the kernel's receive time of each datagram: how old a state really is
        # when the app gets to it (a stall in the app leaves states queued)
        self._stamped = False
        if kernel_stamps:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self.remote = remote
        self.learn_remote = learn_remote
        self.peer = None
        if not learn_remote and remote is not None:
            try:
                self.peer = (socket.gethostbyname(remote[0]), int(remote[1]))
            except OSError:
                self.peer = tuple(remote)
            self.remote = self.peer
        self._tentative = learn_remote and remote is None
        self.foreign_datagrams = 0
        self._on_foreign = None
        self.name = f"udp {self.local[0]}:{self.local[1]}"

    @property
    def local(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def watch_foreign(self, fn: Callable[[tuple, int], None]) -> None:
        """``fn(addr, nbytes)`` for every datagram dropped for its sender."""
        self._on_foreign = fn

    def verified(self, data) -> None:
        """``data`` held a verified message: its sender becomes the peer (once)."""
        if self.peer is None and self.learn_remote:
            src = getattr(data, "src", None)
            if src is not None:
                self.peer = self.remote = src

    def read(self, limit: int | None = None) -> list[bytes]:
        out = []
        peer = self.peer
        stamped = self._stamped
        while limit is None or len(out) < limit:
            try:
                if stamped:
                    data, anc, _flags, addr = self.sock.recvmsg(65535, 64)
                else:
                    data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:   # ICMP port unreachable surfaces here on Linux
                return out
            if peer is not None and addr != peer:
                self.foreign_datagrams += 1
                if self._on_foreign is not None:
                    self._on_foreign(addr, len(data))
                continue
            if peer is not None and not stamped:
                out.append(data)        # nothing to learn from it, no kernel stamp: the bytes as they came
                continue
            if self._tentative and peer is None:
                self.remote = addr
            d = Datagram(data)
            d.src = addr
            if stamped:
                for level, kind, cdata in anc:
                    if kind == _SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        d.stamp_ns = sec * 1_000_000_000 + nsec
            out.append(d)
        return out

    def write(self, data: bytes) -> bool:
        if self.remote is None:
            return False
        try:
            self.sock.sendto(data, self.remote)
            return True
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return False
        except OSError:
            return False

    def close(self) -> None:
        self.sock.close()


class FdTransport(Transport):
    """A byte stream on a file descriptor: a serial port or a pty end.
    Writes that the kernel cannot take now wait in a bounded buffer and are
    flushed when the fd is writable (``attach``)."""

    MAX_PENDING = 1 << 16

    def __init__(self, fd: int, name: str = "fd", owner=None):
        self.fd = fd
        self.name = name
        self._owner = owner            # keeps a pyserial object alive
        os.set_blocking(fd, False)
        self._pending = bytearray()
        self._loop = None
        self.dropped = 0

    def fileno(self) -> int:
        return self.fd

    def read(self, limit: int | None = None) -> list[bytes]:
        out = []
        while limit is None or len(out) < limit:
            try:
                data = os.read(self.fd, 65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as e:
                if e.errno == errno.EIO:     # the other pty end is closed
                    return out
                raise
            if not data:
                return out
            out.append(data)
        return out

    def write(self, data: bytes) -> bool:
        if self._pending:
            if len(self._pending) + len(data) > self.MAX_PENDING:
                self.dropped += 1
                return False
            self._pending += data
            return True
        try:
            n = os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            return False
        if n < len(data):
            self._pending += data[n:]
            if self._loop is not None:
                self._loop.add_writer(self.fd, self._flush)
        return True

    def attach(self, loop) -> None:
        self._loop = loop
        if self._pending:
            loop.add_writer(self.fd, self._flush)

    def _flush(self) -> None:
        try:
            n = os.write(self.fd, self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            n = len(self._pending)
        del self._pending[:n]
        if not self._pending and self._loop is not None:
            self._loop.remove_writer(self.fd)

    def close(self) -> None:
        if self._loop is not None:
            try:
                self._loop.remove_writer(self.fd)
            except Exception:
                pass
        if self._owner is not None:
            self._owner.close()
        else:
            try:
                os.close(self.fd)
            except OSError:
                pass


def open_serial(device: str, baud: int) -> FdTransport:
    """Open a serial device raw (8N1, no flow control) with pyserial."""
    import serial
    try:
        s = serial.Serial(device, baud, timeout=0, write_timeout=0, exclusive=False)
    except (serial.SerialException, OSError, ValueError) as e:
        raise LinkError(f"serial {device}: cannot open ({e})") from None
    return FdTransport(s.fileno(), f"serial {device}:{baud}", owner=s)


def open_transport(url_or_spec) -> Transport:
    spec = parse_url(url_or_spec) if isinstance(url_or_spec, str) else url_or_spec
    if spec.kind == "serial":
        return open_serial(spec.device, spec.baud)
    if spec.kind == "udpin":
        return UdpTransport((spec.host, spec.port), None, learn_remote=True)
    return UdpTransport(("127.0.0.1" if spec.host in ("127.0.0.1", "localhost") else "0.0.0.0", 0),
                        (spec.host, spec.port), learn_remote=False)


# ---------------------------------------------------------------------------
# signing

class _MAVLink(mavlink2.MAVLink):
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



# ---------------------------------------------------------------------------
# fast path for the two messages of the control loop (unsigned links)
#
# pymavlink's generic decode costs ~20 us for an ODOMETRY (field order and
# array handling in Python); the control loop decodes one state and one
# command per period, so these two get a direct struct path that builds
# the very same pymavlink message objects (a user that registers a frame
# handler gets the verified frame itself, for the compiled decoders of
# ``frames``).  Anything unusual (signed, more than one packet, a bad CRC)
# falls back to pymavlink, which counts it.

_HDR = struct.Struct("<BBBBBBBHB")
_ODOM = mavlink2.MAVLink_odometry_message
_ACT = mavlink2.MAVLink_set_actuator_control_target_message
_TSYNC = mavlink2.MAVLink_timesync_message     # asked every 50 ms of state time (the state's age): 1 in ~12 periods
_ODOM_HEAD = struct.Struct("<Q13f")     # time_usec, x y z, q[4], vx vy vz, rates: 60 bytes
_ODOM_TAIL = struct.Struct("<BBBBb")   # frame_id, child_frame_id, reset_counter, estimator_type, quality
_ODOM_SIZE = _ODOM.unpacker.size
_ACT_SIZE = _ACT.unpacker.size


_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)     # fastcrc's, when pymavlink found it
if _MCRF4XX is None:
    def _MCRF4XX(buf, crc: int) -> int:
        """CRC-16/MCRF4XX of buf continued from crc (pymavlink's own, in Python)."""
        c = mavlink2.x25crc()
        c.crc = crc
        c.accumulate(bytes(buf))
        return c.crc


_EXTRA = [bytes((i,)) for i in range(256)]       # a CRC_EXTRA as the one byte the CRC runs on last
_CRC = struct.Struct("<H")


def _crc(buf, extra: int) -> int:
    """MAVLink's CRC-16/MCRF4XX over buf (any bytes-like) and the message's CRC_EXTRA."""
    return _MCRF4XX(_EXTRA[extra], _MCRF4XX(buf, 0xFFFF))    # the CRC runs on: no joined copy


def _unpack_payload(unpacker, frame):
    """The payload fields of a whole MAVLink 2 frame (header, payload, CRC):
    read in place when the payload is full length, else zero-padded first
    (MAVLink 2 drops a payload's trailing zero bytes)."""
    n = frame[1]
    if n == unpacker.size:
        return unpacker.unpack_from(frame, 10)
    return unpacker.unpack(bytes(frame[10:10 + n]).ljust(unpacker.size, b"\0"))


def _decode_odometry(frame, m=None):
    """The message of ``frame``; into ``m`` (an ODOMETRY message to reuse) if given."""
    t = _unpack_payload(_ODOM.unpacker, frame)
    if m is None:
        return _ODOM(t[0], t[56], t[57], t[1], t[2], t[3], list(t[4:8]), t[8], t[9], t[10], t[11], t[12], t[13],
                     list(t[14:35]), list(t[35:56]), t[58], t[59], t[60])
    m.time_usec, m.frame_id, m.child_frame_id, m.x, m.y, m.z = t[0], t[56], t[57], t[1], t[2], t[3]
    m.q, m.vx, m.vy, m.vz = list(t[4:8]), t[8], t[9], t[10]
    m.rollspeed, m.pitchspeed, m.yawspeed = t[11], t[12], t[13]
    m.pose_covariance, m.velocity_covariance = list(t[14:35]), list(t[35:56])
    m.reset_counter, m.estimator_type, m.quality = t[58], t[59], t[60]
    return m


def _decode_actuator(frame, m=None):
    t = _unpack_payload(_ACT.unpacker, frame)
    if m is None:
        return _ACT(t[0], t[9], t[10], t[11], list(t[1:9]))
    m.time_usec, m.group_mlx, m.target_system, m.target_component, m.controls = t[0], t[9], t[10], t[11], list(t[1:9])
    return m


_odom_rest = [None, None, None, b""]     # covariances and tail last encoded, and their bytes
_ODOM_REST_AT = 10 + _ODOM_HEAD.size     # where the covariances start in a frame


def _pack_odometry(buf, m) -> int:
    """The payload of ``m`` packed into ``buf`` at 10 (after the header); its full length."""
    q = m.q
    _ODOM_HEAD.pack_into(buf, 10, m.time_usec, m.x, m.y, m.z, q[0], q[1], q[2], q[3], m.vx, m.vy, m.vz,
                         m.rollspeed, m.pitchspeed, m.yawspeed)
    # the covariances and the frame ids rarely change: encoded again only when they do
    c = _odom_rest
    tail = (m.frame_id, m.child_frame_id, m.reset_counter, m.estimator_type, m.quality)
    if c[0] != m.pose_covariance or c[1] != m.velocity_covariance or c[2] != tail:
        c[3] = b"".join((struct.pack("<21f", *m.pose_covariance), struct.pack("<21f", *m.velocity_covariance),
                         _ODOM_TAIL.pack(*tail)))
        c[0], c[1], c[2] = list(m.pose_covariance), list(m.velocity_covariance), tail
    buf[_ODOM_REST_AT:10 + _ODOM_SIZE] = c[3]
    return _ODOM_SIZE


def _decode_timesync(frame, m=None):
    t = _unpack_payload(_TSYNC.unpacker, frame)
    if m is None:
        return _TSYNC(*t)
    m.tc1, m.ts1 = t
    return m


def _pack_timesync(buf, m) -> int:
    _TSYNC.unpacker.pack_into(buf, 10, m.tc1, m.ts1)
    return _TSYNC.unpacker.size


def _pack_actuator(buf, m) -> int:
    c = m.controls
    _ACT.unpacker.pack_into(buf, 10, m.time_usec, c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7],
                            m.group_mlx, m.target_system, m.target_component)
    return _ACT_SIZE


_FAST_DECODE = {mavlink2.MAVLINK_MSG_ID_ODOMETRY: (_decode_odometry, _ODOM.crc_extra),
                mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: (_decode_actuator, _ACT.crc_extra),
                mavlink2.MAVLINK_MSG_ID_TIMESYNC: (_decode_timesync, _TSYNC.crc_extra)}
_FAST_NAME = {mavlink2.MAVLINK_MSG_ID_ODOMETRY: "ODOMETRY",
              mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: "SET_ACTUATOR_CONTROL_TARGET",
              mavlink2.MAVLINK_MSG_ID_TIMESYNC: "TIMESYNC"}
# type -> packs its payload into a frame buffer at 10 and returns the full payload length
_FAST_ENCODE = {_ODOM: _pack_odometry, _ACT: _pack_actuator, _TSYNC: _pack_timesync}


# ---------------------------------------------------------------------------
# the MAVLink endpoint

@dataclass
class LinkCounters:
    """What a link saw.  ``rx_*`` counts are per packet unless named bytes."""
    rx_bytes: int = 0
    rx_packets: int = 0            # good, accepted messages
    rx_garbage_bytes: int = 0      # bytes that were no MAVLink frame
    rx_bad_crc: int = 0
    rx_bad_packets: int = 0        # bad length, flags, payload
    rx_unsigned_rejected: int = 0  # unsigned while signing is required
    rx_bad_signature: int = 0      # wrong key or replayed timestamp
    rx_truncated: int = 0          # datagrams ending in a partial frame (dropped with the datagram's end)
    rx_foreign: int = 0            # datagrams from another sender than the link's peer (dropped unread)
    rx_unknown: int = 0            # message ids outside the dialect
    rx_wrong_target: int = 0       # addressed to another system/component (counted by the user)
    rx_invalid: int = 0            # NaN/inf or out-of-range fields, non-unit quaternions (by the user)
    rx_duplicate: int = 0          # same state/command twice (by the user)
    rx_out_of_order: int = 0       # older than what was already used (by the user)
    tx_packets: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0
    handler_errors: int = 0        # exceptions in the message handler (a bug: logged, survived)
    by_type: Counter = field(default_factory=Counter)

    def bad_total(self) -> int:
        return (self.rx_bad_crc + self.rx_bad_packets + self.rx_unsigned_rejected + self.rx_bad_signature
                + self.rx_truncated + self.rx_foreign + self.rx_wrong_target + self.rx_invalid + (1 if self.rx_garbage_bytes else 0))

    def as_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "by_type"}
        d["by_type"] = dict(self.by_type)
        return d


class _RateLimitedLog:
    """First few of each kind, then every 100th: bad input cannot flood the log."""

    def __init__(self, logger):
        self.logger = logger
        self.n = Counter()

    def __call__(self, kind: str, msg: str, *args) -> None:
        self.n[kind] += 1
        k = self.n[kind]
        if k <= 3 or k % 100 == 0:
            self.logger.warning("%s (#%d of its kind): " + msg, kind, k, *args)


class MavlinkEndpoint:
    """MAVLink 2 on a :class:`Transport`: our ids, optional signing, counters.

    ``on_message(msg)`` gets every accepted message (a pymavlink object);
    ``tap(packet_bytes)``, when set, gets every packet sent and every packet
    accepted (the raw link for a .tlog); it never stops the link.
    """

    def __init__(self, transport: Transport, sysid: int, compid: int, *,
                 signing_key: bytes | None = None, link_id: int = 0,
                 on_message: Callable | None = None, name: str | None = None):
        self.transport = transport
        self.name = name or transport.name
        self.mav = _MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.sysid, self.compid = sysid, compid
        self.counters = LinkCounters()
        self.on_message = on_message
        self.bad = _RateLimitedLog(log)
        self.signing = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise LinkError("signing key: must be 32 bytes")
            s = self.mav.signing
            s.secret_key = bytes(signing_key)
            s.link_id = link_id & 0xFF
            s.sign_outgoing = True
            s.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 1e5)
            s.allow_unsigned_callback = lambda _mav, msgid: msgid in _UNSIGNED_OK
        self._loop = None
        self.rx_time_ns = 0
        self.rx_stamp_ns = 0           # CLOCK_REALTIME ns the current message reached this host
        self.tap: Callable[[bytes], None] | None = None
        # a datagram holds whole frames: a partial one at its end is never
        # completed by the next datagram's bytes (it would swallow them)
        self._datagrams = bool(getattr(transport, "datagrams", False))
        transport.watch_foreign(self._on_foreign)
        # the per-period messages decoded into one object per type, reused:
        # for a consumer that never keeps a message past its callback (the
        # app's link, the plant's server); off: a new object per message
        self.reuse_messages = False
        self._reused: dict[int, object] = {}
        self._tx = bytearray(10 + 255 + 2)       # the fast encoder's frame: header, payload, CRC
        self._tx_view = memoryview(self._tx)
        # the control loop's frames, compiled (``frames``): msgid -> (handler(frame),
        # CRC_EXTRA byte, name) for a user that takes a whole verified frame
        # instead of a message object (``take_frames``)
        self._frame_take: dict[int, tuple] = {}
        self._frames_ok = not self.signing      # (a signing endpoint verifies every frame with pymavlink)
        self._txf = frames.frame_buffer()
        self._txf_view = memoryview(self._txf)
        self.frame_work = frames.scratch()      # the kernels' aligned work buffer (this endpoint's thread only)

    def _on_foreign(self, addr, nbytes: int) -> None:
        self.counters.rx_foreign += 1
        self.bad("foreign sender", "%s: %d bytes from %s:%d, not the link's peer: dropped", self.name, nbytes, *addr)

    def _tap(self, data: bytes) -> None:
        try:
            self.tap(data)
        except Exception:  # noqa: BLE001 - recording never stops the link
            self.tap = None
            self.warn("tap", "%s: raw link recording failed and was turned off", self.name)

    # -- sending ---------------------------------------------------------
    def send(self, msg) -> bool:
        """Pack and send one pymavlink message (signed when signing is on)."""
        mav = self.mav
        enc = None if self.signing else _FAST_ENCODE.get(type(msg))
        if enc is not None:
            # packed in place into the endpoint's frame buffer: the header, the
            # payload (MAVLink 2 drops its trailing zero bytes), the CRC over a view
            tx = self._tx
            n = enc(tx, msg)
            while n > 1 and tx[9 + n] == 0:
                n -= 1
            mid = msg.id
            _HDR.pack_into(tx, 0, 253, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF, mid >> 16)
            view = self._tx_view
            _CRC.pack_into(tx, 10 + n, _crc(view[1:10 + n], msg.crc_extra))
            buf = bytes(view[:12 + n])
        else:
            buf = msg.pack(mav)
        return self._transmit(buf)

    def _transmit(self, buf: bytes) -> bool:
        """One packed frame out: the sequence number on, tapped, counted."""
        mav = self.mav
        mav.seq = (mav.seq + 1) & 0xFF
        ok = self.transport.write(buf)
        if self.tap is not None:
            self._tap(buf)
        if ok:
            c = self.counters
            c.tx_packets += 1
            c.tx_bytes += len(buf)
        else:
            self.counters.tx_dropped += 1
        return ok

    def send_frame(self, pack, *args) -> bool:
        """Send the frame a compiled packer of :mod:`frames` writes:
        ``pack(buf, work, seq, sysid, compid, *args)`` -> its length (an
        unsigned MAVLink 2 frame).  An endpoint that signs sends the same
        message signed (decoded and packed again: the slow path)."""
        mav = self.mav
        n = pack(self._txf, self.frame_work, mav.seq, mav.srcSystem, mav.srcComponent, *args)
        if self.signing:
            frame = bytes(self._txf_view[:n])
            return self.send(_FAST_DECODE[frame[7] | (frame[8] << 8) | (frame[9] << 16)][0](frame))
        return self._transmit(bytes(self._txf_view[:n]))

    def send_raw(self, data: bytes) -> bool:
        """Bytes as they are (tests inject bad input with this)."""
        return self.transport.write(data)

    # -- receiving -------------------------------------------------------
    def _whole_frame_id(self, data) -> int:
        """The message id when ``data`` is exactly one whole unsigned MAVLink 2
        frame of a fast-path type with a good CRC (on an endpoint that does not
        sign), else -1: anything else goes to pymavlink, which counts it."""
        nb = len(data)
        # (a datagram endpoint's parser is empty between datagrams: see feed)
        if nb >= 12 and data[0] == 253 and not self.signing and nb == data[1] + 12 and data[2] == 0 \
                and (self._datagrams or self.mav.buf_len() == 0):
            mid = data[7] | (data[8] << 8) | (data[9] << 16)
            fast = _FAST_DECODE.get(mid)
            if fast is not None and data[-2] | (data[-1] << 8) == _crc(memoryview(data)[1:-2], fast[1]):
                return mid
        return -1

    def take_frames(self, msgid: int, handler: Callable[[bytes], None] | None) -> None:
        """``handler(frame)`` gets every message ``msgid`` (ODOMETRY,
        SET_ACTUATOR_CONTROL_TARGET or TIMESYNC) that arrives as one whole,
        unsigned datagram with a good CRC -- instead of ``on_message`` getting
        a message object; counted and tapped as any message.  None: off."""
        if handler is None:
            self._frame_take.pop(msgid, None)
        else:
            self._frame_take[msgid] = (handler, _EXTRA[_FAST_DECODE[msgid][1]], _FAST_NAME[msgid])

    def _take_frame(self, data, take) -> bool:
        """Hand ``data`` to its frame handler (``take``: msgid -> handler,
        CRC_EXTRA, name) when it is one whole verified frame of a type that
        has one: the checks of ``_whole_frame_id``, the handler's type first."""
        nb = len(data)
        if nb < 12:
            return False
        t = take.get(data[7] | (data[8] << 8) | (data[9] << 16))
        if t is None or data[0] != 253 or nb != data[1] + 12 or data[2] != 0 \
                or not (self._datagrams or self.mav.buf_len() == 0) \
                or data[-2] | (data[-1] << 8) != _MCRF4XX(t[1], _MCRF4XX(memoryview(data)[1:-2], 0xFFFF)):
            return False
        c = self.counters
        c.rx_bytes += nb
        c.rx_packets += 1
        c.by_type[t[2]] += 1
        if self.tap is not None:
            self._tap(data)
        try:
            t[0](data)
        except Exception as e:  # noqa: BLE001 - a handler bug must not kill the link
            c.handler_errors += 1
            self.bad("handler error", "%s: %s handling a %s frame", self.name, repr(e), t[2])
        return True

    def feed(self, data: bytes) -> list:
        """Parse bytes; return the accepted messages, count the rest."""
        c = self.counters
        c.rx_bytes += len(data)
        mid = self._whole_frame_id(data)
        if mid >= 0:
            fast = _FAST_DECODE[mid]
            if self.reuse_messages:
                m = self._reused.get(mid)
                if m is None:
                    m = self._reused[mid] = fast[0](data)
                else:
                    fast[0](data, m)
                h = m._header
                h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent = data[3], data[1], data[4], data[5], data[6]
            else:
                m = fast[0](data)
                m._header = mavlink2.MAVLink_header(m.id, 0, data[3], data[1], data[4], data[5], data[6])
            m._msgbuf = data
            m._signed = False
            c.rx_packets += 1
            c.by_type[m._type] += 1
            if self.tap is not None:
                self._tap(data)
            return [m]
        msgs = self.mav.parse_buffer(data)
        if self._datagrams and self.mav.buf_len():
            self._reset_parser()
        if not msgs:
            return []
        good = []
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self._count_bad(m)
            elif t.startswith("UNKNOWN_"):
                c.rx_unknown += 1
            else:
                c.rx_packets += 1
                c.by_type[t] += 1
                good.append(m)
                if self.tap is not None:
                    self._tap(bytes(m.get_msgbuf()))
        return good

    def _reset_parser(self) -> None:
        """Drop a partial frame left at the end of a datagram."""
        mv = self.mav
        self.counters.rx_truncated += 1
        self.bad("truncated", "%s: datagram ends in a partial frame (%d bytes): dropped", self.name, mv.buf_len())
        mv.buf = bytearray()
        mv.buf_index = 0
        mv.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mv.have_prefix_error = False

    def _count_bad(self, m) -> None:
        c = self.counters
        reason = str(m.reason)
        if reason == "Bad prefix":
            c.rx_garbage_bytes += len(m.data)
            self.bad("garbage", "%s: %d bytes that are no MAVLink frame", self.name, len(m.data))
        elif "CRC" in reason:
            c.rx_bad_crc += 1
            self.bad("bad CRC", "%s: %s", self.name, reason)
        elif reason == "Invalid signature":
            data = m.data
            signed = len(data) > 2 and data[0] == mavlink2.PROTOCOL_MARKER_V2 and (data[2] & mavlink2.MAVLINK_IFLAG_SIGNED)
            if signed:
                c.rx_bad_signature += 1
                self.bad("bad signature", "%s: wrong key or replayed packet rejected", self.name)
            else:
                c.rx_unsigned_rejected += 1
                self.bad("unsigned", "%s: unsigned packet rejected (signing is on)", self.name)
        else:
            c.rx_bad_packets += 1
            self.bad("bad packet", "%s: %s", self.name, reason)

    def poll(self) -> list:
        """Read and parse everything available now."""
        out = []
        tr = self.transport
        for data in tr.read():
            msgs = self.feed(data)
            if msgs:
                tr.verified(data)
            out += msgs
        return out

    def _on_readable(self) -> None:
        # one datagram per wake-up: the selector is level-triggered, so what is
        # left is served at the next round, and the common case (one datagram
        # waiting, lockstep) costs no second read that can only fail
        self.serve(1 if self._datagrams else None)

    def serve(self, limit: int | None = None) -> int:
        """Read (at most ``limit`` datagrams or reads) and hand every
        accepted message to ``on_message``; the number of reads."""
        cb = self.on_message
        self.rx_time_ns = time.perf_counter_ns()     # when the bytes left the socket (latency origin)
        tr = self.transport
        items = tr.read(limit)
        now_ns = 0
        take = self._frame_take if self._frames_ok else None
        for data in items:
            stamp = getattr(data, "stamp_ns", 0)
            if not stamp:                     # no kernel stamp: the read's time stands for it
                stamp = now_ns = now_ns or time.time_ns()
            self.rx_stamp_ns = stamp
            if take and self._take_frame(data, take):
                tr.verified(data)
                continue
            msgs = self.feed(data)
            if msgs:
                tr.verified(data)
            for m in msgs:
                if cb is not None:
                    try:
                        cb(m)
                    except Exception as e:  # noqa: BLE001 - a handler bug must not kill the link
                        self.counters.handler_errors += 1
                        self.bad("handler error", "%s: %s handling %s", self.name, repr(e), m.get_type())
        return len(items)

    def attach(self, loop, reader: bool = True) -> None:
        """Deliver messages from ``loop``'s reader (call once); ``reader=False``:
        the owner calls ``serve`` itself (a budgeted, lower-priority link)."""
        self._loop = loop
        self.transport.attach(loop)
        if reader:
            loop.add_reader(self.transport.fileno(), self._on_readable)

    def close(self) -> None:
        if self._loop is not None:
            try:
                self._loop.remove_reader(self.transport.fileno())
            except Exception:
                pass
            self._loop = None
        self.transport.close()

    def warn(self, kind: str, msg: str, *args) -> None:
        """Rate-limited warning about bad input the user of the link found."""
        self.bad(kind, "%s: " + msg, self.name, *args)


def open_endpoint(url: str, sysid: int, compid: int, *, signing_key: bytes | None = None,
                  link_id: int = 0, on_message=None) -> MavlinkEndpoint:
    return MavlinkEndpoint(open_transport(url), sysid, compid, signing_key=signing_key,
                           link_id=link_id, on_message=on_message, name=url)
