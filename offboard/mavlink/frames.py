"""The control loop's two MAVLink 2 frames, compiled (pure functions, no I/O).

Every period one ODOMETRY goes from the autopilot to the app and one
SET_ACTUATOR_CONTROL_TARGET comes back.  Built as pymavlink objects they
cost more Python than the control step itself, so these kernels go from
numbers to a whole frame and from a whole frame to numbers in one call:

- ``pack_odometry`` / ``pack_actuator``: header, payload (without its
  trailing zero bytes, as MAVLink 2 sends it) and CRC into a ``uint8``
  buffer; the frame's length.  Unsigned: an endpoint that signs turns the
  frame into a signed one itself (``MavlinkEndpoint.send_frame``).
- ``odometry_state`` / ``actuator_controls``: a whole frame whose CRC the
  endpoint checked -> the numbers, with the checks the link makes on them
  (NaN/inf, a non-unit quaternion, rotor commands outside [0, 1]) in the
  same pass.

The wire format is pymavlink's (``common.xml``, MAVLink 2); the tests hold
every kernel against pymavlink's own pack and decode.  The floats are
float32 on the wire and widened to float64 exactly as pymavlink's decode
does, so a flight is the same to the last bit whichever path decoded it.
"""
from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from .._jit import compiled, njit
from ..control.records import MEASURED, new as new_record
from .codec import BAD_QUATERNION, NOT_FINITE, OK, _MAV_FRAME_LOCAL_NED, _QUAT_TOL, checked_state  # noqa: F401 (the verdicts)

MSG_ODOMETRY = mavlink2.MAVLINK_MSG_ID_ODOMETRY
MSG_SET_ACTUATOR_CONTROL_TARGET = mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
CRC_EXTRA_ODOMETRY = mavlink2.MAVLink_odometry_message.crc_extra
CRC_EXTRA_SET_ACTUATOR_CONTROL_TARGET = mavlink2.MAVLink_set_actuator_control_target_message.crc_extra

# time_usec, 13 floats, 2 x 21 covariances, 5 one-byte fields (233 bytes)
ODOMETRY_PAYLOAD = mavlink2.MAVLink_odometry_message.unpacker.size
# time_usec, 8 controls, group_mlx, target system and component (43 bytes)
ACTUATOR_PAYLOAD = mavlink2.MAVLink_set_actuator_control_target_message.unpacker.size
FRAME_MAX = 10 + 255 + 2         # header, the longest payload, CRC
QUAT_TOL = _QUAT_TOL             # the state decoder's quaternion tolerance (geometry.quat_is_valid's)

# what the decoders say of a frame: codec's verdicts (OK, NOT_FINITE, BAD_QUATERNION), and
OUT_OF_RANGE = 4          # a rotor command outside [0, 1]


def scratch() -> np.ndarray:
    """The aligned work buffer the kernels read and write floats through
    (one per user; never shared between threads)."""
    return np.zeros(256, np.uint8)


def frame_buffer() -> np.ndarray:
    return np.zeros(FRAME_MAX, np.uint8)


@njit
def _x25_byte(crc, b):
    """MAVLink's CRC-16/MCRF4XX, one byte on."""
    t = (b ^ (crc & 0xFF)) & 0xFF
    t = (t ^ (t << 4)) & 0xFF
    return ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF


@njit
def _x25(buf, start, end, crc):
    """The CRC of buf[start:end], continued from ``crc``."""
    for i in range(start, end):
        crc = _x25_byte(crc, np.int64(buf[i]))
    return crc


@njit
def _finish(buf, n_full, seq, sysid, compid, msgid, crc_extra):
    """Header and CRC around the payload at buf[10:10 + n_full]; the frame's length."""
    n = n_full
    while n > 1 and buf[9 + n] == 0:        # MAVLink 2 drops the payload's trailing zeros
        n -= 1
    buf[0] = 253
    buf[1] = n
    buf[2] = 0
    buf[3] = 0
    buf[4] = seq & 0xFF
    buf[5] = sysid & 0xFF
    buf[6] = compid & 0xFF
    buf[7] = msgid & 0xFF
    buf[8] = (msgid >> 8) & 0xFF
    buf[9] = (msgid >> 16) & 0xFF
    crc = _x25_byte(_x25(buf, 1, 10 + n, 0xFFFF), crc_extra)
    buf[10 + n] = crc & 0xFF
    buf[11 + n] = crc >> 8
    return 12 + n


@njit
def _put_u64(buf, at, v):
    for i in range(8):
        buf[at + i] = (v >> (8 * i)) & 0xFF


@njit
def _get_u64(buf, at):
    v = np.uint64(0)
    for i in range(8):
        v |= np.uint64(buf[at + i]) << np.uint64(8 * i)
    return v


@njit
def pack_odometry(buf, work, seq, sysid, compid, time_usec, fields, cov, frame_id, child_frame_id,
                  reset_counter, estimator_type, quality):
    """ODOMETRY: ``fields`` (13: x y z, q w x y z, vx vy vz, rates) and
    ``cov`` (42: pose then velocity covariance) as float32, the one-byte
    fields as given; the frame's length."""
    f = work.view(np.float32)
    for i in range(13):
        f[i] = fields[i]
    for i in range(42):
        f[13 + i] = cov[i]
    _put_u64(buf, 10, np.uint64(time_usec))
    for i in range(55 * 4):
        buf[18 + i] = work[i]
    buf[238] = frame_id
    buf[239] = child_frame_id
    buf[240] = reset_counter
    buf[241] = estimator_type
    buf[242] = quality & 0xFF
    return _finish(buf, ODOMETRY_PAYLOAD, seq, sysid, compid, MSG_ODOMETRY, CRC_EXTRA_ODOMETRY)


@njit
def pack_actuator(buf, work, seq, sysid, compid, time_usec, controls, group, target_system, target_component):
    """SET_ACTUATOR_CONTROL_TARGET: ``controls`` (its first up to 8 values;
    the rest 0) as float32; the frame's length."""
    f = work.view(np.float32)
    m = min(8, controls.shape[0])
    for i in range(8):
        f[i] = controls[i] if i < m else 0.0
    _put_u64(buf, 10, np.uint64(time_usec))
    for i in range(32):
        buf[18 + i] = work[i]
    buf[50] = group
    buf[51] = target_system
    buf[52] = target_component
    return _finish(buf, ACTUATOR_PAYLOAD, seq, sysid, compid, MSG_SET_ACTUATOR_CONTROL_TARGET,
                   CRC_EXTRA_SET_ACTUATOR_CONTROL_TARGET)


@njit
def _payload(frame, work, size):
    """The payload of a whole frame into ``work``, zero-padded to ``size``
    (MAVLink 2 drops trailing zeros); its length on the wire."""
    n = min(frame[1], size)
    for i in range(n):
        work[i] = frame[10 + i]
    for i in range(n, size):
        work[i] = 0
    return n


@njit
def _odometry_state(frame, out, work, tol):
    _payload(frame, work, ODOMETRY_PAYLOAD)
    f32 = work[8:60].view(np.float32)
    g = np.empty(13)
    for i in range(13):
        g[i] = f32[i]
    tu = _get_u64(work, 0)
    return checked_state(g, out, tol, work[229] != _MAV_FRAME_LOCAL_NED), tu


def odometry_state(frame, out, work) -> tuple[int, int]:
    """A whole ODOMETRY frame -> the controller's MEASURED record ``out`` (as
    ``codec.checked_state``: twist rotated to NED unless
    ``child_frame_id`` says it is in NED already); (OK / NOT_FINITE /
    BAD_QUATERNION, time_usec).  ``out`` is untouched unless OK."""
    return _odometry_state(frame, out, work, QUAT_TOL)


def odometry_state_kernel(out, work):
    """``odometry_state``'s kernel as machine code for this record and work
    buffer (``_jit.compiled``): ``k(frame, out, work, QUAT_TOL)`` ->
    (verdict, time_usec); ``frame`` any bytes-like object."""
    return compiled(_odometry_state, bytes(FRAME_MAX), out, work, QUAT_TOL)


@njit
def actuator_controls(frame, out, work):
    """A whole SET_ACTUATOR_CONTROL_TARGET frame -> its first 6 controls in
    ``out`` (float64, always written); (OK / NOT_FINITE / OUT_OF_RANGE,
    time_usec, group_mlx, target_system, target_component)."""
    _payload(frame, work, ACTUATOR_PAYLOAD)
    f32 = work[8:40].view(np.float32)
    status = OK
    for i in range(6):
        v = np.float64(f32[i])
        out[i] = v
        if not np.isfinite(v):
            status = NOT_FINITE
        elif status == OK and (v < 0.0 or v > 1.0):
            status = OUT_OF_RANGE
    return status, _get_u64(work, 0), work[40], work[41], work[42]


def actuator_controls_kernel(out, work):
    """``actuator_controls`` as machine code for this control array and work
    buffer (``_jit.compiled``): ``k(frame, out, work)``; ``frame`` any
    bytes-like object."""
    return compiled(actuator_controls, bytes(FRAME_MAX), out, work)


def warm_kernels() -> None:
    """Compile (or load from the cache) the frame kernels now, before any
    real-time period needs them."""
    buf, work = frame_buffer(), scratch()
    fields = np.zeros(13)
    fields[3] = 1.0
    n = pack_odometry(buf, work, 0, 1, 1, 1, fields, np.full(42, np.nan), 1, 12, 0, 0, 100)
    odometry_state(bytes(buf[:n]), new_record(MEASURED), work)
    n = pack_actuator(buf, work, 0, 1, 1, 1, np.zeros(6), 0, 1, 1)
    actuator_controls(bytes(buf[:n]), np.zeros(6), work)
