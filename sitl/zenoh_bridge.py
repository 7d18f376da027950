"""The plant's zenoh bridge: the simulated vehicle answers like PX4 with its
zenoh module (``hexa plant --bridge zenoh``, ``hexa sim --transport zenoh``).

:class:`PlantZenohEndpoint` is one more link of the ``sitl.autopilot.Autopilot``
(``add_endpoint``): the autopilot keeps every rule (modes, arming, the
offboard entry rule, COM_OF_LOSS_T and its failsafe, lockstep) and speaks
MAVLink messages to its links; this endpoint translates them to and from
PX4's uORB topics on zenoh, with PX4's keys, encodings (trailing bytes after
the CDR message, the 33-byte attachment) and rmw_zenoh liveliness tokens:

autopilot says                   published on
ODOMETRY (every physics step)    ``<domain>/fmu/out/vehicle_odometry`` (pose NED, velocity body FRD,
                                 timestamp = the autopilot's time now, timestamp_sample = the time of
                                 the sample the state describes, as PX4's EKF2 stamps them)
HEARTBEAT                        ``.../vehicle_status`` (nav_state, arming_state, failsafe as PX4 sets them)
COMMAND_ACK                      ``.../vehicle_command_ack``
EXTENDED_SYS_STATE               ``.../vehicle_land_detected``

received on                      handed to the autopilot as
``/fmu/in/offboard_control_mode`` the offboard heartbeat (direct_actuator only): what COM_OF_LOSS_T watches
``/fmu/in/actuator_motors``      SET_ACTUATOR_CONTROL_TARGET (time_usec = timestamp_sample); it
                                 does not by itself keep offboard alive, as on PX4
``/fmu/in/vehicle_command``      COMMAND_LONG (source ids from the message)

Like PX4's subscriber, a payload longer than the message's buffer or shorter
than its header is dropped and counted.
"""
from __future__ import annotations

import logging
import time

from pymavlink.dialects.v20 import common as mav

from offboard.mavlink.codec import px4_mode_of
from offboard.px4_zenoh import convert as cv
from offboard.px4_zenoh.link import TOPIC_TYPES, MavView, _Translator
from offboard.px4_zenoh.messages import TRAILING_MARGIN
from offboard.px4_zenoh.node import ZenohNode

log = logging.getLogger("hexa.plant")

PLANT_PUBLISHES = ("vehicle_odometry", "vehicle_status", "vehicle_command_ack", "vehicle_land_detected")
PLANT_SUBSCRIBES = ("offboard_control_mode", "actuator_motors", "vehicle_command")


class PlantZenohEndpoint(_Translator):
    """The vehicle's end of the zenoh bridge, served by an Autopilot."""

    def __init__(self, node: ZenohNode, autopilot, *, sysid: int = 1, compid: int = 1, name: str | None = None):
        super().__init__(node, name or f"zenoh bridge domain {node.domain}")
        self.ap = autopilot
        self.ids = (sysid, compid)
        r = self.reg
        self._pub = {t: node.publisher(t) for t in PLANT_PUBLISHES}
        for t in PLANT_SUBSCRIBES:
            node.subscribe(t, lambda k, p, a, ns, t=t: self._on_sample(t, k, p, a, ns))
        self.tokens = node.declare_tokens(publishes=PLANT_PUBLISHES, subscribes=PLANT_SUBSCRIBES)
        self._odom = r.new("VehicleOdometry", pose_frame=cv.POSE_FRAME_NED,
                           velocity_frame=cv.VELOCITY_FRAME_BODY_FRD)
        self._odom.position_variance[:] = self._odom.orientation_variance[:] = self._odom.velocity_variance[:] = 1e-4
        self._status = r.new("VehicleStatus", system_id=sysid, component_id=compid,
                             system_type=mav.MAV_TYPE_HEXAROTOR, vehicle_type=1, pre_flight_checks_pass=True,
                             power_input_valid=True, safety_off=True)
        self._ack = r.new("VehicleCommandAck")
        self._land = r.new("VehicleLandDetected", landed=True, maybe_landed=True, ground_contact=True, at_rest=True)
        self._t_us = 0
        self._t0 = time.monotonic()
        self._max_len = {t: 4 + r.struct_size[TOPIC_TYPES[t]] + TRAILING_MARGIN for t in PLANT_SUBSCRIBES}
        self._act = MavView(mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, "SET_ACTUATOR_CONTROL_TARGET",
                            target_system=sysid, target_component=compid, group_mlx=0, keeps_offboard_alive=False)

    def _now_us(self) -> int:
        return self._t_us or int((time.monotonic() - self._t0) * 1e6)

    # -- in ---------------------------------------------------------------------
    def _on_sample(self, topic: str, key: str, payload: bytes, att, rx_ns: int) -> None:
        if len(payload) > self._max_len[topic]:
            self.counters.rx_bad_packets += 1
            self.warn("bad payload", "%s: %d bytes, more than the %d its buffer holds: dropped", topic,
                      len(payload), self._max_len[topic])
            return
        m = self._decode(topic, key, payload)
        if m is None:
            return
        self.rx_time_ns = rx_ns
        if topic == "actuator_motors":
            v = self._act
            v._src = self.ids
            v.time_usec = int(m.timestamp_sample)
            v.controls = m.control[:8].tolist()
            self._deliver(v)
        elif topic == "offboard_control_mode":
            if m.direct_actuator:
                self.ap.offboard_control_mode()
            else:
                self.counters.rx_invalid += 1
                self.warn("offboard mode", "offboard_control_mode without direct_actuator: this plant flies "
                          "only direct actuator control over zenoh")
        elif topic == "vehicle_command":
            self._deliver(MavView(mav.MAVLINK_MSG_ID_COMMAND_LONG, "COMMAND_LONG",
                                  (int(m.source_system), int(m.source_component)),
                                  target_system=int(m.target_system), target_component=int(m.target_component),
                                  command=int(m.command), confirmation=int(m.confirmation),
                                  param1=float(m.param1), param2=float(m.param2), param3=float(m.param3),
                                  param4=float(m.param4), param5=float(m.param5), param6=float(m.param6),
                                  param7=float(m.param7)))

    # -- out ----------------------------------------------------------------------
    def send(self, msg) -> bool:
        mid = msg.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_ODOMETRY:
            o = self._odom
            o.timestamp_sample = int(msg.time_usec)
            self._t_us = o.timestamp = max(int(self.ap.now_us()), int(msg.time_usec))
            o.position[:] = (msg.x, msg.y, msg.z)
            o.q[:] = msg.q
            o.velocity[:] = (msg.vx, msg.vy, msg.vz)          # body FRD, as the MAVLink link sends it
            o.angular_velocity[:] = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            return self._publish(self._pub["vehicle_odometry"], "VehicleOdometry", o, True)
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            s = self._status
            main, sub = px4_mode_of(msg.custom_mode)
            nav = cv.nav_state_of(main, sub)
            now = self._now_us()
            if nav != s.nav_state:
                s.nav_state_timestamp = now
            armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed and s.arming_state != cv.ARMING_STATE_ARMED:
                s.armed_time = now
            s.timestamp = now
            s.nav_state = s.nav_state_user_intention = s.nav_state_display = nav
            s.arming_state = cv.ARMING_STATE_ARMED if armed else cv.ARMING_STATE_DISARMED
            s.failsafe = msg.system_status == mav.MAV_STATE_CRITICAL
            if s.failsafe:
                s.nav_state_user_intention = cv.NAV_OFFBOARD
            return self._publish(self._pub["vehicle_status"], "VehicleStatus", s, True)
        if mid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            a = self._ack
            a.timestamp = self._now_us()
            a.command, a.result = int(msg.command), int(msg.result)
            a.target_system, a.target_component = int(msg.target_system), int(msg.target_component)
            a.from_external = True
            return self._publish(self._pub["vehicle_command_ack"], "VehicleCommandAck", a, True)
        if mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            d = self._land
            d.timestamp = self._now_us()
            landed = msg.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            d.landed = d.maybe_landed = d.ground_contact = d.at_rest = landed
            return self._publish(self._pub["vehicle_land_detected"], "VehicleLandDetected", d, True)
        if mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            return True          # PX4's log messages do not go over the bridge
        return True


def add_zenoh_bridge(ap, *, listen=(), connect=(), mode: str = "peer", domain: int = 0,
                     name: str = "hexa plant", poll: bool = False, release: str | None = None) -> PlantZenohEndpoint:
    """Open a zenoh session and serve it from ``ap`` as its onboard link
    (``poll``: the app will share the session, see ``ZenohNode``; ``release``:
    the PX4 release whose message definitions the plant speaks)."""
    node = ZenohNode(mode=mode, listen=listen, connect=connect, domain=domain, name=name, poll=poll,
                     release=release)
    try:
        ep = PlantZenohEndpoint(node, ap)
    except Exception:
        node.close()
        raise
    ap.add_endpoint(ep, "onboard")
    return ep
