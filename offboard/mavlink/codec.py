"""What crosses the MAVLink boundary, as pure functions (no I/O).

One place decides how the 13-float state the controller reads maps to
ODOMETRY fields and back, so the in-process loop (``sitl.inproc``) and the
real link quantise identically.

ODOMETRY (#331): ``frame_id`` MAV_FRAME_LOCAL_NED for the pose, ``child_frame_id``
MAV_FRAME_BODY_FRD for the twist -- per the MAVLink spec ``vx, vy, vz`` are in
the child frame, so the link carries *body* FRD velocity and the receiver
rotates it back to NED with the quaternion it received (the float32 one:
sender and receiver use the very same rotation).  Angular rates are body
FRD, quaternion w, x, y, z body FRD -> NED, position NED: no other conversion.

PX4 custom mode (``custom_mode`` of HEARTBEAT, param2/param3 of
MAV_CMD_DO_SET_MODE): main mode in bits 16-23, sub mode in bits 24-31.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit
from ..control.records import MEASURED, new as new_record
from ..geometry import quat_is_valid, quat_to_rot

_MAV_FRAME_LOCAL_NED = 1

# ---- PX4 modes -------------------------------------------------------------
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

MODE_NAMES = {
    (PX4_MAIN_MANUAL, 0): "MANUAL", (PX4_MAIN_ALTCTL, 0): "ALTCTL", (PX4_MAIN_POSCTL, 0): "POSCTL",
    (PX4_MAIN_ACRO, 0): "ACRO", (PX4_MAIN_OFFBOARD, 0): "OFFBOARD", (PX4_MAIN_STABILIZED, 0): "STABILIZED",
    (PX4_MAIN_AUTO, PX4_AUTO_READY): "AUTO_READY", (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF): "AUTO_TAKEOFF",
    (PX4_MAIN_AUTO, PX4_AUTO_LOITER): "AUTO_LOITER", (PX4_MAIN_AUTO, PX4_AUTO_MISSION): "AUTO_MISSION",
    (PX4_MAIN_AUTO, PX4_AUTO_RTL): "AUTO_RTL", (PX4_MAIN_AUTO, PX4_AUTO_LAND): "AUTO_LAND",
}


# AUTOPILOT_VERSION.capabilities bit 10: MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET
# (MAVLink has since renamed it RESERVED3); PX4 <= 1.13 sets it, and obeys
CAP_SET_ACTUATOR_TARGET = 1 << 10


def px4_version_of(sw: int) -> tuple[int, int, int]:
    """(major, minor, patch) of AUTOPILOT_VERSION.flight_sw_version."""
    return (int(sw) >> 24) & 0xFF, (int(sw) >> 16) & 0xFF, (int(sw) >> 8) & 0xFF


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode``."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


def px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_mode_of(custom_mode)
    return MODE_NAMES.get((main, sub if main == PX4_MAIN_AUTO else 0), f"MODE({main},{sub})")


# ---- state <-> ODOMETRY ------------------------------------------------------
@dataclass
class OdometryFields:
    """The ODOMETRY fields of one state (SI units, float32 values).

    pos: m, NED · q: w, x, y, z body FRD -> NED · vel_body: m/s, FRD (child
    frame) · omega: rad/s, FRD."""
    pos: np.ndarray
    q: np.ndarray
    vel_body: np.ndarray
    omega: np.ndarray


@njit
def encode_odometry(x, out):
    """out (13): pos, q, vel in FRD body, omega -- each rounded to float32."""
    for i in range(7):
        out[i] = np.float32(x[i])
    R = quat_to_rot(out[3:7])
    for i in range(3):
        out[7 + i] = np.float32(R[0, i] * x[7] + R[1, i] * x[8] + R[2, i] * x[9])
    for i in range(10, 13):
        out[i] = np.float32(x[i])


@njit
def decode_odometry(f, out):
    """ODOMETRY fields (pos, q, body vel, omega: the message's order) -> the
    controller's MEASURED record (:mod:`offboard.control.records`), velocity
    rotated to NED."""
    for i in range(3):
        out.position[i] = f[i]
    for i in range(4):
        out.q[i] = f[3 + i]
    R = quat_to_rot(f[3:7])
    for i in range(3):
        out.velocity[i] = R[i, 0] * f[7] + R[i, 1] * f[8] + R[i, 2] * f[9]
    for i in range(3):
        out.angular_velocity[i] = f[10 + i]


@njit
def _copy_fields(f, out):
    """ODOMETRY fields whose twist is already in NED -> MEASURED record."""
    for i in range(3):
        out.position[i] = f[i]
        out.velocity[i] = f[7 + i]
        out.angular_velocity[i] = f[10 + i]
    for i in range(4):
        out.q[i] = f[3 + i]


def odometry_fields(x: np.ndarray) -> OdometryFields:
    """The 13-float state (pos, quat, vel NED, omega) as ODOMETRY carries it."""
    f = np.empty(13)
    encode_odometry(np.asarray(x, float), f)
    return OdometryFields(f[0:3], f[3:7], f[7:10], f[10:13])


@njit
def _decode_0d(f, out, body_twist):
    """decode_odometry (body twist) or a copy (NED twist) into a 0-d record."""
    if body_twist:
        decode_odometry(f, out[()])
    else:
        _copy_fields(f, out[()])


_QUAT_TOL = quat_is_valid.__defaults__[0]     # the one tolerance of geometry.quat_is_valid

# what the link's checks say of a received state (``checked_state``)
OK, NOT_FINITE, BAD_QUATERNION = 0, 2, 3
WHY = {NOT_FINITE: "NaN/inf fields", BAD_QUATERNION: "a non-unit quaternion"}


@njit
def checked_state(f, out, tol, body_twist):
    """The control loop's decode of the 13 ODOMETRY fields ``f`` into ``out``
    (a MEASURED record, 0-d; like decode_odometry) and OK -- or, ``out``
    untouched, NOT_FINITE for a NaN/inf field, BAD_QUATERNION for a
    quaternion whose norm is off by more than tol (``geometry.quat_is_valid``
    with its tolerance), in one compiled pass."""
    for i in range(13):
        if not math.isfinite(f[i]):
            return NOT_FINITE
    n = math.sqrt(f[3] * f[3] + f[4] * f[4] + f[5] * f[5] + f[6] * f[6])
    if abs(n - 1.0) > tol:
        return BAD_QUATERNION
    _decode_0d(f, out, body_twist)
    return OK


def state_from_odometry(msg, out=None):
    """A pymavlink ODOMETRY message -> MEASURED record (vel rotated to NED
    unless the sender says the twist is in MAV_FRAME_LOCAL_NED already)."""
    x = new_record(MEASURED) if out is None else out
    q = msg.q
    f = np.array((msg.x, msg.y, msg.z, q[0], q[1], q[2], q[3], msg.vx, msg.vy, msg.vz,
                  msg.rollspeed, msg.pitchspeed, msg.yawspeed))
    _decode_0d(f, x, msg.child_frame_id != _MAV_FRAME_LOCAL_NED)
    return x


def all_finite(values) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def warm_kernels() -> None:
    """Compile (or load from the cache) the link's kernels now, before any
    real-time period needs them."""
    x = np.zeros(13)
    x[3] = 1.0
    f = np.empty(13)
    encode_odometry(x, f)
    out = new_record(MEASURED)
    checked_state(f, out, _QUAT_TOL, True)
    checked_state(f, out, _QUAT_TOL, False)
