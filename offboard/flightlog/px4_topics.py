"""PX4-standard topics in the flight log, so PX4 users' tools have their views.

Flight Review, PlotJuggler's PX4 layouts and PX4's own scripts read
``vehicle_attitude``, ``vehicle_local_position``, ``vehicle_odometry``,
``actuator_motors``, ``vehicle_status`` and ``vehicle_land_detected``.  The
recorder writes them beside the controller's own topics, with PX4's field
names, types and units: the field list of each topic is read from PX4's
message definition (``offboard/px4_zenoh/msg/*.msg``, and
``offboard/flightlog/px4_msg/`` for those the zenoh bridge does not ship), so
the log's format is PX4's, field for field (nested message types excepted:
none of these has one).

What goes in (the controller's view of the flight, never the plant's truth):

* ``vehicle_attitude.q``, ``vehicle_odometry.{position,q,velocity,angular_velocity}``
  (``pose_frame`` = ``velocity_frame`` = NED), ``vehicle_local_position.{x,y,z,vx,vy,vz,
  z_deriv,heading}`` with the ``*_valid`` flags: the fused state the app read
  (MEASURED record).  Variances, accelerations, resets, global reference: NaN / 0.
* ``actuator_motors.control[0..5]``: the normalised rotor commands sent ([0, 1]),
  ``[6..11]`` NaN (unused); NaN on rows not commanded (PX4: NaN = motor stopped/disarmed).
* ``vehicle_status.arming_state`` (2 armed / 1 disarmed), ``nav_state`` and
  ``nav_state_user_intention``: OFFBOARD (14) while commanded; after the commands stop,
  the autopilot's mode as the app reported it (``autopilot mode X`` events), AUTO_LAND
  (18) by default on 'landing' rows; ``failsafe`` true on 'failsafe' rows.
* ``vehicle_land_detected.landed`` (and ``maybe_landed``, ``ground_contact``):
  the autopilot's landed state as the app reported it (``landed`` / ``in the air``
  events); an in-process flight has no autopilot: in the air.

Decimated to ``log.px4_topics_hz`` (default 50 Hz; PX4's logger also logs these at
its own rates, e.g. vehicle_attitude at 50 Hz in its default profile).  Packed with
numpy, one buffer per topic per batch: the control loop never sees it.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

__all__ = ["PX4_TOPICS", "msg_fields", "Px4Topics", "NAV_STATES"]

_MSG_DIRS = (Path(__file__).resolve().parents[1] / "px4_zenoh" / "msg", Path(__file__).resolve().parent / "px4_msg")

#: topic -> message type
PX4_TOPICS = {
    "vehicle_attitude": "VehicleAttitude",
    "vehicle_local_position": "VehicleLocalPosition",
    "vehicle_odometry": "VehicleOdometry",
    "actuator_motors": "ActuatorMotors",
    "vehicle_status": "VehicleStatus",
    "vehicle_land_detected": "VehicleLandDetected",
}

#: PX4's NAVIGATION_STATE_* by the mode name the app reports (VehicleStatus.msg)
NAV_STATES = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "AUTO_MISSION": 3, "AUTO_LOITER": 4, "AUTO_RTL": 5,
              "POSITION_SLOW": 6, "ALTITUDE_CRUISE": 8, "ACRO": 10, "DESCEND": 12, "TERMINATION": 13,
              "OFFBOARD": 14, "STAB": 15, "AUTO_TAKEOFF": 17, "AUTO_LAND": 18, "AUTO_FOLLOW_TARGET": 19,
              "AUTO_PRECLAND": 20, "ORBIT": 21}
NAV_OFFBOARD, NAV_AUTO_LAND = 14, 18
ARMING_DISARMED, ARMING_ARMED = 1, 2

_ULOG_TYPE = {"float32": "float", "float64": "double", "bool": "bool", "uint8": "uint8_t", "int8": "int8_t",
              "uint16": "uint16_t", "int16": "int16_t", "uint32": "uint32_t", "int32": "int32_t",
              "uint64": "uint64_t", "int64": "int64_t", "char": "char"}
_NP_TYPE = {"float": "<f4", "double": "<f8", "bool": "u1", "uint8_t": "u1", "int8_t": "i1", "uint16_t": "<u2",
            "int16_t": "<i2", "uint32_t": "<u4", "int32_t": "<i4", "uint64_t": "<u8", "int64_t": "<i8",
            "char": "i1"}
_FIELD = re.compile(r"^\s*([A-Za-z0-9_]+)(?:\[(\d+)\])?\s+([A-Za-z_][A-Za-z0-9_]*)\s*(#.*)?$")


def msg_fields(msg_type: str) -> list[tuple[str, str]]:
    """The ULog ``(type, name)`` fields of a PX4 message (constants and the
    leading ``timestamp`` left out: the writer adds it)."""
    for d in _MSG_DIRS:
        p = d / f"{msg_type}.msg"
        if p.is_file():
            break
    else:
        raise FileNotFoundError(f"PX4 message definition {msg_type}.msg not found")
    out = []
    for line in p.read_text().splitlines():
        m = _FIELD.match(line)
        if not m or "=" in line.split("#")[0]:
            continue
        base, count, name = m.group(1), m.group(2), m.group(3)
        t = _ULOG_TYPE[base]
        if name == "timestamp":
            continue
        out.append((f"{t}[{count}]" if count else t, name))
    return out


def _dtype(fields) -> np.dtype:
    parts = [("size", "<u2"), ("kind", "u1"), ("msg_id", "<u2"), ("timestamp", "<u8")]
    for t, name in fields:
        m = re.match(r"^(\w+)(?:\[(\d+)\])?$", t)
        parts.append((name, _NP_TYPE[m.group(1)], (int(m.group(2)),)) if m.group(2) else
                     (name, _NP_TYPE[m.group(1)]))
    return np.dtype(parts)       # packed: the ULog wire layout of a 'D' message


class Px4Topics:
    """Declares the PX4 topics on a ULog writer and packs them from rows."""

    def __init__(self, writer, n_phases: int, every: int):
        from .events import PHASE_FAILSAFE, PHASE_LANDING
        self.every = max(1, int(every))
        self.landing, self.failsafe = n_phases + PHASE_LANDING, n_phases + PHASE_FAILSAFE
        self.mode = None          # the autopilot's mode as the app reported it
        self.landed = False
        self.armed_seen = None
        self._dt = {}
        self._topic = {}
        self._nan = {}
        self._tmpl = {}
        for name, msg in PX4_TOPICS.items():
            fields = msg_fields(msg)
            topic = writer.add_topic(name, fields)
            dt = _dtype(fields)
            assert dt.itemsize == topic.record_bytes, (name, dt.itemsize, topic.record_bytes)
            self._dt[name], self._topic[name] = dt, topic
            # defaults: floats NaN (unknown, as PX4 marks invalid), integers 0
            z = np.zeros(1, dt)
            for f in dt.names[4:]:
                if dt[f].base.kind == "f":
                    z[f] = np.nan
            z["size"], z["kind"], z["msg_id"] = topic.record_bytes - 3, ord("D"), topic.msg_id
            self._nan[name] = z

    def on_event(self, text: str) -> None:
        """Follow the app's events: the autopilot's mode and landed state."""
        if text.startswith("autopilot mode "):
            self.mode = text[len("autopilot mode "):].split()[0]
        elif text in ("landed", "autopilot: landed"):
            self.landed = True
        elif text == "in the air":
            self.landed = False
        elif text == "armed":
            self.armed_seen = True
        elif text == "disarmed":
            self.armed_seen = False

    def final(self, t_us: int) -> list[tuple[bytes, int]]:
        """One last vehicle_status and vehicle_land_detected sample at ``t_us``
        (after the last row) with what the app said last: the landing and
        disarm often arrive after the last row was packed."""
        ts = np.array([t_us], np.uint64)
        r = self._rows("vehicle_status", 1)
        r["timestamp"] = ts
        r["arming_state"] = ARMING_DISARMED if self.armed_seen is False else ARMING_ARMED
        nav = NAV_STATES.get(self.mode, NAV_AUTO_LAND) if self.mode not in (None, "OFFBOARD") else NAV_AUTO_LAND
        r["nav_state"] = r["nav_state_user_intention"] = r["nav_state_display"] = nav
        r["vehicle_type"], r["system_type"] = 1, 13
        r["system_id"], r["component_id"] = 1, 1
        s = r
        r = self._rows("vehicle_land_detected", 1)
        r["timestamp"] = ts
        r["landed"] = r["maybe_landed"] = r["ground_contact"] = r["at_rest"] = bool(self.landed)
        return [(s.tobytes(), t_us), (r.tobytes(), t_us)]

    def _rows(self, name, k):
        """k rows of the topic's defaults (a copy of a cached template)."""
        key = (name, k)
        t = self._tmpl.get(key)
        if t is None:
            t = self._tmpl[key] = np.repeat(self._nan[name], k).tobytes()
        return np.frombuffer(bytearray(t), self._dt[name])      # a byte copy: no per-field copy

    def pack(self, rec, a: int, b: int) -> list[tuple[bytes, int]]:
        """(buffer, last timestamp µs) per topic for rows [a, b) decimated."""
        first = a + (-a) % self.every
        idx = np.arange(first, b, self.every)
        k = idx.size
        if k == 0:
            return []
        ts = np.round(rec.t[idx] * 1e6).astype(np.uint64)
        meas, ph = rec.meas[idx], rec.phase[idx]
        cmd = rec.out["rotors"]["command"][idx]
        commanded = np.isfinite(cmd).all(axis=1)
        q, p, v, w = meas["q"], meas["position"], meas["velocity"], meas["angular_velocity"]
        bufs = []

        r = self._rows("vehicle_attitude", k)
        r["timestamp"] = r["timestamp_sample"] = ts
        r["q"] = q
        bufs.append(r)

        r = self._rows("vehicle_odometry", k)
        r["timestamp"] = r["timestamp_sample"] = ts
        r["pose_frame"] = 1          # POSE_FRAME_NED
        r["velocity_frame"] = 1      # VELOCITY_FRAME_NED
        r["position"], r["q"], r["velocity"], r["angular_velocity"] = p, q, v, w
        bufs.append(r)

        r = self._rows("vehicle_local_position", k)
        r["timestamp"] = r["timestamp_sample"] = ts
        for f in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid", "heading_good_for_control"):
            r[f] = 1
        r["x"], r["y"], r["z"] = p[:, 0], p[:, 1], p[:, 2]
        r["vx"], r["vy"], r["vz"], r["z_deriv"] = v[:, 0], v[:, 1], v[:, 2], v[:, 2]
        qw, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        r["heading"] = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        for f in ("vxy_max", "vz_max", "hagl_max_z", "hagl_max_xy"):
            r[f] = math.inf          # PX4: INFINITY when no limit
        bufs.append(r)

        r = self._rows("actuator_motors", k)
        r["timestamp"] = r["timestamp_sample"] = ts
        r["control"][:, :6] = cmd
        bufs.append(r)

        armed = ARMING_ARMED if self.armed_seen is not False else ARMING_DISARMED
        nav_after = NAV_STATES.get(self.mode, NAV_AUTO_LAND) if self.mode != "OFFBOARD" else NAV_AUTO_LAND
        r = self._rows("vehicle_status", k)
        r["timestamp"] = ts
        r["arming_state"] = np.where(commanded, ARMING_ARMED, armed)
        nav = np.where(commanded, NAV_OFFBOARD, nav_after)
        r["nav_state"] = r["nav_state_user_intention"] = r["nav_state_display"] = nav
        r["failsafe"] = ph == self.failsafe
        r["vehicle_type"] = 1        # VEHICLE_TYPE_ROTARY_WING
        r["system_type"] = 13        # MAV_TYPE_HEXAROTOR
        r["system_id"], r["component_id"] = 1, 1
        bufs.append(r)

        r = self._rows("vehicle_land_detected", k)
        r["timestamp"] = ts
        landed = np.full(k, bool(self.landed) and not commanded.all()) & ~commanded
        r["landed"] = r["maybe_landed"] = r["ground_contact"] = landed
        r["at_rest"] = landed
        bufs.append(r)
        t_last = int(ts[-1])
        return [(buf.tobytes(), t_last) for buf in bufs]
