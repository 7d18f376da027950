"""The per-period MAVLink 2 messages (ODOMETRY, SET_ACTUATOR_CONTROL_TARGET,
TIMESYNC) packed into and read from frames with struct, as pymavlink's
message objects (pure functions, no I/O); the CRC.  ``frames`` has the
compiled kernels that skip the message objects altogether."""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2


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
