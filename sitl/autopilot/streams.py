"""The telemetry a PX4 sends, built from the simulated vehicle's state:
one builder per MAVLink message, the default rates per link kind (PX4's
"onboard" and "normal" mavlink modes, trimmed to what this vehicle has)."""
from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from offboard.geometry import quat_to_rot, rot_to_euler
from offboard.mavlink.codec import CAP_SET_ACTUATOR_TARGET, px4_custom_mode

from .commander import AUTO_MODES, Mode, Status

PX4_VERSION = (1, 13, 3)          # the last PX4 line with SET_ACTUATOR_CONTROL_TARGET pass-through
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 488.0   # PX4 SITL's default home
_M_PER_DEG_LAT = 111_320.0

MODE_TO_PX4 = {Mode.MANUAL: (1, 0), Mode.ALTCTL: (2, 0), Mode.POSCTL: (3, 0), Mode.ACRO: (5, 0),
               Mode.OFFBOARD: (6, 0), Mode.STABILIZED: (7, 0), Mode.AUTO_READY: (4, 1),
               Mode.AUTO_TAKEOFF: (4, 2), Mode.AUTO_LOITER: (4, 3), Mode.AUTO_MISSION: (4, 4),
               Mode.AUTO_RTL: (4, 5), Mode.AUTO_LAND: (4, 6)}
PX4_TO_MODE = {v: k for k, v in MODE_TO_PX4.items()}

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | CAP_SET_ACTUATOR_TARGET)

_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_PREARM_CHECK)
_NAN21 = [float("nan")] + [0.0] * 20
_STATUS = {Status.UNINIT: mav.MAV_STATE_UNINIT, Status.STANDBY: mav.MAV_STATE_STANDBY,
           Status.ACTIVE: mav.MAV_STATE_ACTIVE, Status.CRITICAL: mav.MAV_STATE_CRITICAL}

M = mav
# default stream rates (Hz) per link kind; ODOMETRY None = the control rate.  No
# ODOMETRY on a ground station's link (PX4 sends none there).
DEFAULT_STREAMS = {
    "onboard": {M.MAVLINK_MSG_ID_ODOMETRY: None, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
                M.MAVLINK_MSG_ID_ATTITUDE: 10.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
                M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
                M.MAVLINK_MSG_ID_SYS_STATUS: 2.0, M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
                M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0, M.MAVLINK_MSG_ID_TIMESYNC: 10.0},
    "gcs": {M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
            M.MAVLINK_MSG_ID_VFR_HUD: 4.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
            M.MAVLINK_MSG_ID_HOME_POSITION: 0.5, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
            M.MAVLINK_MSG_ID_TIMESYNC: 10.0},
}
# any of these may be switched on or requested on either link
STREAMABLE = frozenset(set(DEFAULT_STREAMS["onboard"]) | set(DEFAULT_STREAMS["gcs"]))


def heartbeat(ap):
    c = ap.commander
    mode = c.mode
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode in (Mode.MANUAL, Mode.ACRO, Mode.STABILIZED, Mode.ALTCTL, Mode.POSCTL):
        base |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode not in (Mode.MANUAL, Mode.ACRO):
        base |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in AUTO_MODES or mode is Mode.OFFBOARD or mode is Mode.POSCTL:
        base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode in AUTO_MODES or mode is Mode.OFFBOARD:
        base |= mav.MAV_MODE_FLAG_AUTO_ENABLED
    if c.armed:
        base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, base,
                                         px4_custom_mode(*MODE_TO_PX4[mode]), _STATUS[c.status(ap.now_us())], 3)


def autopilot_version():
    a, b, c = PX4_VERSION
    sw = (a << 24) | (b << 16) | (c << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL
    return mav.MAVLink_autopilot_version_message(CAPABILITIES, sw, sw, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, 0x48455841, [0] * 18)


def _battery(ap):
    cap_As = 5.0 * 3600.0
    rem = max(0.0, 1.0 - ap.charge_used_As / cap_As)
    current = 0.3 + 0.45 * float(np.sum(ap.rotor_thrust()))
    volt = 14.0 + 2.8 * rem - 0.01 * current
    return rem, current, volt


def build(ap, msgid: int):
    """The message ``msgid`` now, or None when this vehicle has none."""
    if msgid == mav.MAVLINK_MSG_ID_ODOMETRY:      # every period: first, and nothing else computed
        return odometry(ap, ap.odometry_stamp_us())      # the sample's time (PX4: timestamp_sample)
    x, now = ap.x, ap.now_us()
    ms = (now // 1000) & 0xFFFFFFFF
    if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
        return heartbeat(ap)
    if msgid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
        q = x[3:7]
        return mav.MAVLink_attitude_quaternion_message(ms, q[0], q[1], q[2], q[3], x[10], x[11], x[12])
    if msgid == mav.MAVLINK_MSG_ID_ATTITUDE:
        r, p, y = rot_to_euler(quat_to_rot(x[3:7]))
        return mav.MAVLink_attitude_message(ms, r, p, y, x[10], x[11], x[12])
    if msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        return mav.MAVLink_local_position_ned_message(ms, x[0], x[1], x[2], x[7], x[8], x[9])
    if msgid in (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_GPS_RAW_INT, mav.MAVLINK_MSG_ID_VFR_HUD):
        lat = HOME_LAT_DEG + x[0] / _M_PER_DEG_LAT
        lon = HOME_LON_DEG + x[1] / (_M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT_DEG)))
        hdg_deg = math.degrees(rot_to_euler(quat_to_rot(x[3:7]))[2]) % 360
        gs = math.hypot(x[7], x[8])
        if msgid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return mav.MAVLink_global_position_int_message(ms, int(lat * 1e7), int(lon * 1e7),
                                                           int((HOME_ALT_M - x[2]) * 1000), int(-x[2] * 1000),
                                                           int(x[7] * 100), int(x[8] * 100), int(x[9] * 100),
                                                           int(hdg_deg * 100))
        if msgid == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            cog = int(math.degrees(math.atan2(x[8], x[7])) % 360 * 100) if gs > 0.05 else 65535
            return mav.MAVLink_gps_raw_int_message(now, mav.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7),
                                                   int((HOME_ALT_M - x[2]) * 1000), 80, 120, int(gs * 100), cog, 12)
        _, current, _ = _battery(ap)
        thr = int(min(100.0, 100.0 * float(np.sum(ap.rotor_thrust())) / max(1e-9, 6 * ap.airframe.lam_max)))
        return mav.MAVLink_vfr_hud_message(0.0, gs, int(hdg_deg), thr, HOME_ALT_M - x[2], -x[9])
    if msgid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        c = ap.commander
        if ap.landed:
            ls_ = mav.MAV_LANDED_STATE_ON_GROUND
        elif c.armed and c.mode is Mode.AUTO_LAND:
            ls_ = mav.MAV_LANDED_STATE_LANDING
        elif c.armed and c.mode is Mode.AUTO_TAKEOFF:
            ls_ = mav.MAV_LANDED_STATE_TAKEOFF
        else:
            ls_ = mav.MAV_LANDED_STATE_IN_AIR
        return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, ls_)
    if msgid == mav.MAVLINK_MSG_ID_SYS_STATUS:
        rem, current, volt = _battery(ap)
        return mav.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS, 200, int(volt * 1000),
                                              int(current * 100), int(rem * 100), 0, 0, 0, 0, 0, 0)
    if msgid == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
        rem, current, volt = _battery(ap)
        cells = [int(volt * 1000 / 4)] * 4 + [65535] * 6
        return mav.MAVLink_battery_status_message(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO,
                                                  32767, cells, int(current * 100), int(ap.charge_used_As / 3.6),
                                                  -1, int(rem * 100))
    if msgid == mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
        lam = ap.rotor_thrust()
        lmax = max(1e-9, float(ap.airframe.lam_max))
        pwm = [int(1000 + 1000 * min(1.0, max(0.0, float(v) / lmax))) if ap.armed else 900 for v in lam]
        return mav.MAVLink_servo_output_raw_message(now & 0xFFFFFFFF, 0, *pwm, 0, 0)
    if msgid == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
        return mav.MAVLink_system_time_message(int(time.time() * 1e6), ms)
    if msgid == mav.MAVLINK_MSG_ID_TIMESYNC:
        return mav.MAVLink_timesync_message(0, now * 1000)       # a request: tc1 = 0, ts1 = our clock in ns
    if msgid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return autopilot_version()
    if msgid == mav.MAVLINK_MSG_ID_HOME_POSITION:
        h = ap.home
        return mav.MAVLink_home_position_message(int(HOME_LAT_DEG * 1e7), int(HOME_LON_DEG * 1e7),
                                                 int(HOME_ALT_M * 1000), h[0], h[1], h[2],
                                                 [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, now)
    return None


def odometry(ap, time_usec: int):
    """The ODOMETRY of the state last published, stamped ``time_usec`` (the
    server's one reused message object)."""
    v, o = ap.odom_values, ap.server.odom
    o.time_usec = time_usec
    o.x, o.y, o.z = v[0], v[1], v[2]
    o.q = v[3:7]
    o.vx, o.vy, o.vz = v[7], v[8], v[9]
    o.rollspeed, o.pitchspeed, o.yawspeed = v[10], v[11], v[12]
    return o


def odometry_template():
    return mav.MAVLink_odometry_message(0, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 0, 0, 0,
                                        [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, _NAN21, _NAN21, 0,
                                        mav.MAV_ESTIMATOR_TYPE_MOCAP, 100)
