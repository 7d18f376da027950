"""PX4 uORB messages <-> what the flight stack reads and writes (pure, no I/O).

The controller's state is 13 floats ``x = pos NED (m), quaternion w, x, y, z
body FRD -> NED, velocity NED (m/s), angular rate body FRD (rad/s)``.

VehicleOdometry (PX4 msg/versioned/VehicleOdometry.msg): ``position`` in
``pose_frame`` (NED = 1 accepted; FRD = 2, a world frame of arbitrary
heading, is refused: the scenario's walls are in NED), ``q`` body FRD ->
pose frame (Hamilton, w first), ``velocity`` in ``velocity_frame`` (NED = 1,
or BODY_FRD = 3 rotated to NED with the received quaternion, exactly like
the MAVLink ODOMETRY path of ``offboard.mavlink.codec``), ``angular_velocity``
body FRD.  PX4 writes NaN into fields it does not know: any NaN in those four
makes the sample invalid.  ``timestamp_sample`` (when the estimate is valid)
is the state's time; ``timestamp`` (when it was published) is not used.

ActuatorMotors: ``control[0..5]`` = rotors 1..6, normalised thrust in [0, 1];
channels 7..12 NaN (PX4: NaN = disarmed / unused).
"""
from __future__ import annotations


import numpy as np

from ..mavlink.codec import (PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_READY, PX4_AUTO_RTL,
                             PX4_AUTO_TAKEOFF, PX4_MAIN_ACRO, PX4_MAIN_ALTCTL, PX4_MAIN_AUTO, PX4_MAIN_MANUAL,
                             PX4_MAIN_OFFBOARD, PX4_MAIN_POSCTL, PX4_MAIN_STABILIZED, _QUAT_TOL, BAD_QUATERNION,
                             NOT_FINITE, OK, WHY as _STATE_WHY, checked_state, encode_odometry)  # noqa: F401 (the verdicts)

POSE_FRAME_NED = 1
VELOCITY_FRAME_NED = 1
VELOCITY_FRAME_BODY_FRD = 3
N_ROTORS = 6
N_CONTROLS = 12

# verdicts of state_from_odometry: the MAVLink link's (OK, NOT_FINITE, BAD_QUATERNION), and
BAD_FRAME = 1
WHY = {BAD_FRAME: "an unsupported pose/velocity frame", **_STATE_WHY}

# PX4 vehicle_status.nav_state <-> (main, sub) custom mode (PX4 commander's mapping)
NAV_MANUAL, NAV_ALTCTL, NAV_POSCTL, NAV_AUTO_MISSION, NAV_AUTO_LOITER, NAV_AUTO_RTL = 0, 1, 2, 3, 4, 5
NAV_ACRO, NAV_OFFBOARD, NAV_STAB, NAV_AUTO_TAKEOFF, NAV_AUTO_LAND = 10, 14, 15, 17, 18
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
_NAV_OF_MODE = {
    (PX4_MAIN_MANUAL, 0): NAV_MANUAL, (PX4_MAIN_ALTCTL, 0): NAV_ALTCTL, (PX4_MAIN_POSCTL, 0): NAV_POSCTL,
    (PX4_MAIN_ACRO, 0): NAV_ACRO, (PX4_MAIN_OFFBOARD, 0): NAV_OFFBOARD, (PX4_MAIN_STABILIZED, 0): NAV_STAB,
    (PX4_MAIN_AUTO, PX4_AUTO_MISSION): NAV_AUTO_MISSION, (PX4_MAIN_AUTO, PX4_AUTO_LOITER): NAV_AUTO_LOITER,
    (PX4_MAIN_AUTO, PX4_AUTO_RTL): NAV_AUTO_RTL, (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF): NAV_AUTO_TAKEOFF,
    (PX4_MAIN_AUTO, PX4_AUTO_LAND): NAV_AUTO_LAND, (PX4_MAIN_AUTO, PX4_AUTO_READY): NAV_AUTO_LOITER,
}
_MODE_OF_NAV = {v: k for k, v in _NAV_OF_MODE.items() if k != (PX4_MAIN_AUTO, PX4_AUTO_READY)}


def nav_state_of(main: int, sub: int) -> int:
    """vehicle_status.nav_state for a PX4 custom mode (main, sub)."""
    return _NAV_OF_MODE.get((main, sub if main == PX4_MAIN_AUTO else 0), NAV_MANUAL)


def mode_of_nav_state(nav: int) -> tuple[int, int]:
    """(main, sub) custom mode of a nav_state; unknown ones -> (0, 0)."""
    return _MODE_OF_NAV.get(int(nav), (0, 0))


def state_from_odometry(m, out) -> int:
    """Fill ``out`` (a MEASURED record, 0-d: offboard/control/records.py)
    from a VehicleOdometry and return OK, or return a
    verdict (``out`` untouched): BAD_FRAME, NOT_FINITE, BAD_QUATERNION."""
    if m.pose_frame != POSE_FRAME_NED or m.velocity_frame not in (VELOCITY_FRAME_NED, VELOCITY_FRAME_BODY_FRD):
        return BAD_FRAME
    f = np.concatenate((m.position, m.q, m.velocity, m.angular_velocity)).astype(np.float64)
    return checked_state(f, out, _QUAT_TOL, m.velocity_frame == VELOCITY_FRAME_BODY_FRD)


def fill_odometry(m, x: np.ndarray, t_us: int, scratch: np.ndarray) -> None:
    """The plant's fused state ``x`` into VehicleOdometry ``m`` (in place):
    the float32 quantisation and body-FRD velocity of the MAVLink ODOMETRY
    path, so a lockstep flight is bit-identical to the in-process one."""
    encode_odometry(x, scratch)
    m.timestamp = m.timestamp_sample = int(t_us)
    m.pose_frame = POSE_FRAME_NED
    m.velocity_frame = VELOCITY_FRAME_BODY_FRD
    m.position[:] = scratch[0:3]
    m.q[:] = scratch[3:7]
    m.velocity[:] = scratch[7:10]
    m.angular_velocity[:] = scratch[10:13]


def fill_motors(m, cmd, t_us: int, t_sample_us: int) -> None:
    """Rotor commands 1..6 in [0, 1] into ActuatorMotors ``m`` (unused: NaN)."""
    m.timestamp = int(t_us)
    m.timestamp_sample = int(t_sample_us)
    c = m.control
    c[:N_ROTORS] = cmd[:N_ROTORS]
    c[N_ROTORS:] = np.nan


def motors_valid(m) -> bool:
    """Rotors 1..6 finite and in [0, 1] (channels 7..12 are not ours)."""
    c = m.control[:N_ROTORS]
    return bool(np.all(np.isfinite(c)) and c.min() >= 0.0 and c.max() <= 1.0)
