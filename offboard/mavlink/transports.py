"""MAVLink transports: bytes in, bytes out over UDP and serial (layer 2, I/O).

URLs, as MAVSDK and pymavlink write them:

``udpin://HOST:PORT``    bind HOST:PORT and answer whoever talks to us (``udp://`` too:
                         MAVSDK's and pymavlink's ``udp`` listens)
``udpout://HOST:PORT``   bind an ephemeral port and send to HOST:PORT
``serial:///dev/ttyACM0:921600`` or ``serial:/dev/ttyACM0:921600``  a serial device
                         (a pseudo-terminal works the same)

A :class:`Transport` moves bytes (``fileno``, ``read``, ``write``) and knows
nothing of MAVLink; :class:`links.MavlinkEndpoint` puts the codec on top.
"""
from __future__ import annotations

import errno
import os
import re
import socket
import struct
from dataclasses import dataclass
from typing import Callable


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
    read_one = None       # a datagram transport's reader of one datagram (or None: none waiting), if it has one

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

    def read_one(self):
        """The next datagram, as ``read`` hands them out, or None when none
        is waiting (the event loop's reader takes one per wake-up)."""
        peer = self.peer
        stamped = self._stamped
        sock = self.sock
        while True:
            try:
                if stamped:
                    data, anc, _flags, addr = sock.recvmsg(65535, 64)
                else:
                    data, addr = sock.recvfrom(65535)
            except OSError:   # nothing waiting (or ICMP port unreachable: it surfaces here on Linux)
                return None
            if peer is not None and addr != peer:
                self.foreign_datagrams += 1
                if self._on_foreign is not None:
                    self._on_foreign(addr, len(data))
                continue
            if peer is not None and not stamped:
                return data        # nothing to learn from it, no kernel stamp: the bytes as they came
            if self._tentative and peer is None:
                self.remote = addr
            d = Datagram(data)
            d.src = addr
            if stamped:
                for level, kind, cdata in anc:
                    if kind == _SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        d.stamp_ns = sec * 1_000_000_000 + nsec
            return d

    def read(self, limit: int | None = None) -> list[bytes]:
        out = []
        while limit is None or len(out) < limit:
            d = self.read_one()
            if d is None:
                return out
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
