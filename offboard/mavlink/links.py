"""MAVLink links: the endpoint that puts MAVLink 2 on a transport (layer 2, I/O).

A :class:`MavlinkEndpoint` puts the MAVLink 2 codec (pymavlink's wire
format; ``wire`` and ``frames`` for the per-period messages), signing
(``signing``) and counters on top of a :mod:`transports` Transport and hands
every good message to one callback from the asyncio loop's reader -- no
queue, no task switch on the hot path.  Bad input (garbage bytes, bad CRC,
unsigned or badly signed packets, unknown ids) is counted in
:class:`LinkCounters`, logged (rate-limited) and dropped: a link never
raises for what arrives on it.  URLs: see :mod:`transports`.
"""
from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field, fields
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from .._jit import compiled
from . import frames
from .signing import SIGNING_EPOCH_S, UNSIGNED_OK, SigningMAVLink
from .transports import LinkError, Transport, open_transport
from .wire import _CRC, _EXTRA, _FAST_DECODE, _FAST_ENCODE, _FAST_NAME, _HDR, _MCRF4XX, _crc

log = logging.getLogger("hexa.link")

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
        self.mav = SigningMAVLink(None, srcSystem=sysid, srcComponent=compid)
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
            s.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
            s.allow_unsigned_callback = lambda _mav, msgid: msgid in UNSIGNED_OK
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
        frame = bytes(self._txf_view[:pack(self._txf, self.frame_work, self.mav.seq, self.sysid, self.compid, *args)])
        if self.signing:
            return self.send(_FAST_DECODE[frame[7] | (frame[8] << 8) | (frame[9] << 16)][0](frame))
        return self._transmit(frame)

    def packer(self, pack, *args):
        """``pack`` of :mod:`frames` as machine code for this endpoint's
        buffers and arguments of the types of ``args`` (those after the
        header's: ``_jit.compiled``), for ``send_frame``: a per-period
        sender that passes the same buffers every time skips numba's dispatch."""
        return compiled(pack, self._txf, self.frame_work, 0, 0, 0, *args)

    def send_raw(self, data: bytes) -> bool:
        """Bytes as they are (tests inject bad input with this)."""
        return self.transport.write(data)

    # -- receiving -------------------------------------------------------
    def _whole_frame(self, data, extra: bytes) -> bool:
        """``data`` (12 bytes or more) is exactly one whole unsigned MAVLink 2
        frame whose CRC, run on over its CRC_EXTRA byte ``extra``, is good --
        on an endpoint that does not sign: the fast paths' one test; anything
        else goes to pymavlink, which counts it.  (A datagram endpoint's parser
        is empty between datagrams: see feed.)"""
        return (data[0] == 253 and not self.signing and len(data) == data[1] + 12 and data[2] == 0
                and (self._datagrams or self.mav.buf_len() == 0)
                and data[-2] | (data[-1] << 8) == _MCRF4XX(extra, _MCRF4XX(memoryview(data)[1:-2], 0xFFFF)))

    def take_frames(self, msgid: int, handler: Callable[[bytes], None] | None) -> None:
        """``handler(frame)`` gets every message ``msgid`` (ODOMETRY,
        SET_ACTUATOR_CONTROL_TARGET or TIMESYNC) that arrives as one whole,
        unsigned datagram with a good CRC -- instead of ``on_message`` getting
        a message object; counted and tapped as any message.  None: off."""
        key = msgid.to_bytes(3, "little")        # keyed by the frame's own three msgid bytes
        if handler is None:
            self._frame_take.pop(key, None)
        else:
            self._frame_take[key] = (handler, _EXTRA[_FAST_DECODE[msgid][1]], _FAST_NAME[msgid])

    def _take_frame(self, data) -> bool:
        """Hand ``data`` to its frame handler when it is a whole verified
        frame of a type that has one (the handler's type looked up first)."""
        t = self._frame_take.get(data[7:10])
        if t is None or len(data) < 12 or not self._whole_frame(data, t[1]):
            return False
        c = self.counters
        c.rx_bytes += len(data)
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
        mid = data[7] | (data[8] << 8) | (data[9] << 16) if len(data) >= 12 else -1
        fast = _FAST_DECODE.get(mid)
        if fast is not None and self._whole_frame(data, _EXTRA[fast[1]]):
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

    def _serve_datagram(self) -> None:
        """``serve(1)`` with the fewest steps, for the event loop's reader on
        a transport that reads one datagram at a time (UDP): the control
        loop's path, one state or one command a wake-up."""
        self.rx_time_ns = time.perf_counter_ns()
        tr = self.transport
        data = tr.read_one()
        if data is None:
            return
        self.rx_stamp_ns = getattr(data, "stamp_ns", 0) or time.time_ns()
        if self._take_frame(data):
            tr.verified(data)
        else:
            self._deliver(data)

    def serve(self, limit: int | None = None) -> int:
        """Read (at most ``limit`` datagrams or reads) and hand every
        accepted message to ``on_message``; the number of reads."""
        self.rx_time_ns = time.perf_counter_ns()     # when the bytes left the socket (latency origin)
        tr = self.transport
        items = tr.read(limit)
        now_ns = 0
        take = self._frame_take
        for data in items:
            stamp = getattr(data, "stamp_ns", 0)
            if not stamp:                     # no kernel stamp: the read's time stands for it
                stamp = now_ns = now_ns or time.time_ns()
            self.rx_stamp_ns = stamp
            if take and self._take_frame(data):
                tr.verified(data)
            else:
                self._deliver(data)
        return len(items)

    def _deliver(self, data) -> None:
        """Parse one read's bytes; every accepted message to ``on_message``."""
        msgs = self.feed(data)
        if not msgs:
            return
        self.transport.verified(data)
        cb = self.on_message
        if cb is None:
            return
        for m in msgs:
            try:
                cb(m)
            except Exception as e:  # noqa: BLE001 - a handler bug must not kill the link
                self.counters.handler_errors += 1
                self.bad("handler error", "%s: %s handling %s", self.name, repr(e), m.get_type())

    def attach(self, loop, reader: bool = True) -> None:
        """Deliver messages from ``loop``'s reader (call once); ``reader=False``:
        the owner calls ``serve`` itself (a budgeted, lower-priority link)."""
        self._loop = loop
        self.transport.attach(loop)
        if reader:
            fast = self._datagrams and self.transport.read_one is not None
            loop.add_reader(self.transport.fileno(), self._serve_datagram if fast else self._on_readable)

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
