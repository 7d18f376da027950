"""The offboard app's link to PX4 over its zenoh bridge (layer 2, I/O).

``hexa fly --connect zenoh/tcp/HOST:7447``: :class:`ZenohEndpoint` offers
the offboard app exactly what it uses of ``offboard.mavlink.links.MavlinkEndpoint``
(``send``, ``on_message``, ``attach``, ``counters``, ``warn``, ``rx_time_ns``,
``close``), translating at the boundary, so the same app, controller,
watchdog and safe abort fly over either transport:

in (PX4 publishes)                          handed to the app as
``/fmu/out/vehicle_odometry``               ODOMETRY (time_usec = timestamp_sample)
``/fmu/out/vehicle_status``                 HEARTBEAT (custom mode from nav_state, armed, failsafe)
``/fmu/out/vehicle_command_ack``            COMMAND_ACK
``/fmu/out/vehicle_land_detected``          EXTENDED_SYS_STATE (landed state)

out (the app sends)                         published as
SET_ACTUATOR_CONTROL_TARGET                 ``/fmu/in/actuator_motors`` (rotors 1..6, NaN beyond;
                                            timestamp_sample = the state's), plus
                                            ``/fmu/in/offboard_control_mode`` (direct_actuator)
                                            every 1 / px4_zenoh.offboard_mode_rate_hz of state time
COMMAND_LONG (arm, DO_SET_MODE)             ``/fmu/in/vehicle_command``
COMMAND_LONG SET_MESSAGE_INTERVAL           answered here UNSUPPORTED: PX4 sets its own rates
HEARTBEAT                                   nothing (liveliness tokens say we are here)

Bad input is counted like on MAVLink: payloads that do not decode
(``rx_bad_packets``), foreign frames (``rx_invalid``); NaN, non-unit
quaternions, duplicates and reorders reach the app, which counts them as it
does for ODOMETRY.  A sample whose key carries another type hash is another
PX4 message version: it is refused, counted (``rx_version_mismatch``) and
``version_mismatch`` holds one line naming topic and hashes.
"""
from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from ..mavlink.codec import px4_custom_mode
from ..mavlink.links import LinkCounters, _RateLimitedLog
from . import convert as cv
from .messages import TOPICS, DecodeError, VersionMismatch, check_peer_hash, parse_entity_token, parse_key
from .node import ZenohLinkError, ZenohNode

log = logging.getLogger("hexa.px4_zenoh")

APP_SUBSCRIBES = ("vehicle_odometry", "vehicle_status", "vehicle_command_ack", "vehicle_land_detected")
APP_PUBLISHES = ("offboard_control_mode", "actuator_motors", "vehicle_command")
TOPIC_TYPES = {name: t.type for name, t in TOPICS.items()}


class MavView:
    """A MAVLink-message-shaped view of a PX4 message: the attributes the
    app (or the plant) reads, ``get_msgId``, ``get_type`` and the source ids."""

    def __init__(self, msgid: int, name: str, src=(1, 1), **fields):
        self._id, self._name, self._src = msgid, name, src
        self.__dict__.update(fields)

    def get_msgId(self) -> int:
        return self._id

    def get_type(self) -> str:
        return self._name

    def get_srcSystem(self) -> int:
        return self._src[0]

    def get_srcComponent(self) -> int:
        return self._src[1]


@dataclass
class ZenohCounters(LinkCounters):
    rx_version_mismatch: int = 0

    def bad_total(self) -> int:
        return super().bad_total() + self.rx_version_mismatch


def parse_zenoh_url(url: str) -> str:
    """``zenoh/tcp/HOST:PORT`` (or ``zenoh:tcp/HOST:PORT``) -> the zenoh endpoint ``tcp/HOST:PORT``."""
    u = (url or "").strip()
    for pre in ("zenoh/", "zenoh:", "zenoh://"):
        if u.startswith(pre):
            ep = u[len(pre):]
            proto, sep, rest = ep.partition("/")
            if sep and proto in ("tcp", "udp", "tls", "quic", "serial", "unixsock-stream") and rest:
                return ep
    raise ZenohLinkError(f"zenoh link URL {url!r}: expected zenoh/tcp/HOST:PORT (e.g. zenoh/tcp/127.0.0.1:7447)")


class _Translator:
    """What both ends share: counters, rate-limited warnings, decode with version check."""

    def __init__(self, node: ZenohNode, name: str):
        self.node = node
        self.reg = node.reg
        self.name = name
        self.counters = ZenohCounters()
        self.bad = _RateLimitedLog(log)
        self.version_mismatch = ""
        self._checked: set[str] = set()
        self.rx_time_ns = 0
        self.on_message = None

    def warn(self, kind: str, msg: str, *args) -> None:
        self.bad(kind, "%s: " + msg, self.name, *args)

    def _decode(self, topic: str, key: str, payload: bytes):
        """The message, or None (counted) for another version or a bad payload."""
        c = self.counters
        c.rx_bytes += len(payload)
        if key not in self._checked:
            try:
                check_peer_hash(self.reg, topic, parse_key(key).type_hash)
            except (DecodeError, VersionMismatch) as e:
                c.rx_version_mismatch += 1
                if not self.version_mismatch:
                    self.version_mismatch = str(e)
                    log.error("%s: %s", self.name, e)
                return None
            self._checked.add(key)
        try:
            m = self.reg.decode(TOPIC_TYPES[topic], payload)
        except DecodeError as e:
            c.rx_bad_packets += 1
            self.warn("bad payload", "%s", e)
            return None
        c.rx_packets += 1
        c.by_type[topic] += 1
        return m

    def _deliver(self, view) -> None:
        cb = self.on_message
        if cb is not None:
            try:
                cb(view)
            except Exception:  # noqa: BLE001 - logged and survived, like MavlinkEndpoint
                self.counters.handler_errors += 1
                log.exception("%s: message handler failed", self.name)

    def _publish(self, pub, typ: str, msg, trailing_like_px4: bool = False) -> bool:
        data = self.reg.encode_like_px4(typ, msg) if trailing_like_px4 else self.reg.encode(typ, msg)
        ok = pub.put(data)
        c = self.counters
        if ok:
            c.tx_packets += 1
            c.tx_bytes += len(data)
        else:
            c.tx_dropped += 1
        return ok

    def attach(self, loop) -> None:
        self.node.attach(loop)

    def close(self) -> None:
        self.node.close()


class ZenohEndpoint(_Translator):
    """The app's end: PX4's /fmu/out topics in, /fmu/in topics out."""

    def __init__(self, node: ZenohNode, *, app_ids=(1, mav.MAV_COMP_ID_ONBOARD_COMPUTER),
                 offboard_mode_rate_hz: float = 10.0, name: str | None = None):
        super().__init__(node, name or f"zenoh domain {node.domain}")
        self.app_ids = app_ids
        self.vehicle_ids = (1, 1)          # vehicle_status.system_id / component_id
        self._ocm_period_us = 1e6 / float(offboard_mode_rate_hz)
        self._last_ocm_us = None
        self._last_ocm_wall = 0.0
        self._nav_state = -1
        self._pub = {t: node.publisher(t) for t in APP_PUBLISHES}
        for t in APP_SUBSCRIBES:
            node.subscribe(t, lambda k, p, a, ns, t=t: self._on_sample(t, k, p, a, ns))
        node.declare_tokens(publishes=APP_PUBLISHES, subscribes=APP_SUBSCRIBES)
        r = self.reg
        self._motors = r.new("ActuatorMotors")
        self._ocm = r.new("OffboardControlMode", direct_actuator=True)
        self._cmd = r.new("VehicleCommand")
        self._odom = MavView(mav.MAVLINK_MSG_ID_ODOMETRY, "ODOMETRY")

    # -- in ---------------------------------------------------------------------
    def _on_sample(self, topic: str, key: str, payload: bytes, att, rx_ns: int) -> None:
        m = self._decode(topic, key, payload)
        if m is None:
            return
        self.rx_time_ns = rx_ns
        src = self.vehicle_ids
        if topic == "vehicle_odometry":
            if m.pose_frame != cv.POSE_FRAME_NED or m.velocity_frame not in (cv.VELOCITY_FRAME_NED,
                                                                            cv.VELOCITY_FRAME_BODY_FRD):
                self.counters.rx_invalid += 1
                self.warn("frame", "vehicle_odometry in pose frame %d / velocity frame %d dropped "
                          "(NED pose, NED or body-FRD velocity expected)", m.pose_frame, m.velocity_frame)
                return
            v = self._odom
            v._src = src
            v.time_usec = int(m.timestamp_sample)
            v.x, v.y, v.z = m.position.tolist()
            v.q = m.q.tolist()
            v.vx, v.vy, v.vz = m.velocity.tolist()
            v.rollspeed, v.pitchspeed, v.yawspeed = m.angular_velocity.tolist()
            v.child_frame_id = (mav.MAV_FRAME_BODY_FRD if m.velocity_frame == cv.VELOCITY_FRAME_BODY_FRD
                                else mav.MAV_FRAME_LOCAL_NED)
            self._deliver(v)
        elif topic == "vehicle_status":
            self.vehicle_ids = src = (int(m.system_id) or 1, int(m.component_id) or 1)
            self._nav_state = int(m.nav_state)
            main, sub = cv.mode_of_nav_state(m.nav_state)
            armed = m.arming_state == cv.ARMING_STATE_ARMED
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            status = mav.MAV_STATE_CRITICAL if m.failsafe else (mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY)
            self._deliver(MavView(mav.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT", src, type=mav.MAV_TYPE_HEXAROTOR,
                                  autopilot=mav.MAV_AUTOPILOT_PX4, base_mode=base,
                                  custom_mode=px4_custom_mode(main, sub), system_status=status))
        elif topic == "vehicle_command_ack":
            self._deliver(MavView(mav.MAVLINK_MSG_ID_COMMAND_ACK, "COMMAND_ACK", src, command=int(m.command),
                                  result=int(m.result), progress=int(m.result_param1),
                                  result_param2=int(m.result_param2), target_system=int(m.target_system),
                                  target_component=int(m.target_component)))
        elif topic == "vehicle_land_detected":
            if m.landed:
                ls = mav.MAV_LANDED_STATE_ON_GROUND
            elif self._nav_state == cv.NAV_AUTO_LAND:
                ls = mav.MAV_LANDED_STATE_LANDING
            else:
                ls = mav.MAV_LANDED_STATE_IN_AIR
            self._deliver(MavView(mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE", src,
                                  vtol_state=mav.MAV_VTOL_STATE_UNDEFINED, landed_state=ls))

    # -- before arming -------------------------------------------------------------
    def graph_problems(self, keys) -> tuple[list[str], bool]:
        """Mismatch lines for the vehicle's rmw_zenoh tokens among ``keys``
        (liveliness keys), and whether the vehicle subscribes to actuator_motors."""
        problems, motors_seen = [], False
        for k in keys:
            e = parse_entity_token(k)
            if e is None or k.split("/")[8] == f"px4_{self.node.guid}":      # our own tokens
                continue
            topic = e.topic_path.rsplit("/", 1)[-1]
            ours = APP_PUBLISHES if e.kind == "MS" else APP_SUBSCRIBES
            if topic not in ours or e.topic_path != TOPICS[topic].path:
                continue
            motors_seen |= topic == "actuator_motors" and e.kind == "MS"
            try:
                check_peer_hash(self.reg, topic, e.type_hash)
            except VersionMismatch as err:
                problems.append(str(err))
        return problems, motors_seen

    async def preflight_problem(self) -> str:
        """One line if the vehicle speaks another PX4 message version ('' if not)."""
        if self.version_mismatch:
            return self.version_mismatch
        keys = await asyncio.get_running_loop().run_in_executor(None, self.node.graph, 1.0)
        problems, motors_seen = self.graph_problems(keys)
        if problems:
            self.version_mismatch = problems[0]
            return problems[0]
        if not motors_seen:
            log.warning("%s: no rmw_zenoh token of a PX4 subscriber to /fmu/in/actuator_motors: the message "
                        "versions of what we send cannot be checked (PX4 built without CONFIG_ZENOH_RMW_LIVELINESS, "
                        "or actuator_motors not in its zenoh subscriber list)", self.name)
        return ""

    # -- out ----------------------------------------------------------------------
    def send(self, msg) -> bool:
        mid = msg.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            return self._send_motors(msg.controls, int(msg.time_usec))
        if mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self._local_ack(msg.command, mav.MAV_RESULT_UNSUPPORTED)
                return True
            return self._send_command(msg)
        return True              # heartbeats and the rest: nothing to send over the bridge

    def _send_motors(self, controls, t_sample_us: int) -> bool:
        now_us = time.monotonic_ns() // 1000
        # offboard_control_mode first, at its rate in the time of the states the
        # commands answer (lockstep: sim time), or of the wall while priming
        t_ocm = t_sample_us if t_sample_us else None
        due = (self._last_ocm_us is None or t_ocm is None or t_ocm - self._last_ocm_us >= self._ocm_period_us
               or t_ocm < self._last_ocm_us)
        if t_ocm is None:
            due = time.monotonic() - self._last_ocm_wall >= self._ocm_period_us * 1e-6
        if due:
            self._ocm.timestamp = now_us
            self._publish(self._pub["offboard_control_mode"], "OffboardControlMode", self._ocm)
            self._last_ocm_wall = time.monotonic()
            if t_ocm is not None:
                self._last_ocm_us = t_ocm
        m = self._motors
        cv.fill_motors(m, controls, now_us, t_sample_us)
        return self._publish(self._pub["actuator_motors"], "ActuatorMotors", m)

    def _send_command(self, msg) -> bool:
        c = self._cmd
        c.timestamp = time.monotonic_ns() // 1000
        c.param1, c.param2, c.param3, c.param4 = msg.param1, msg.param2, msg.param3, msg.param4
        c.param5, c.param6, c.param7 = msg.param5, msg.param6, msg.param7
        c.command = int(msg.command)
        c.target_system, c.target_component = int(msg.target_system), int(msg.target_component)
        c.source_system, c.source_component = self.app_ids
        c.confirmation = int(msg.confirmation) & 0xFF
        c.from_external = True
        return self._publish(self._pub["vehicle_command"], "VehicleCommand", c)

    def _local_ack(self, command: int, result: int) -> None:
        view = MavView(mav.MAVLINK_MSG_ID_COMMAND_ACK, "COMMAND_ACK", self.vehicle_ids, command=command,
                       result=result, progress=0, result_param2=0, target_system=self.app_ids[0],
                       target_component=self.app_ids[1])
        loop = self.node._loop
        if loop is not None:
            loop.call_soon(self._deliver, view)


def open_zenoh_endpoint(url: str, cfg, *, app_ids=(1, mav.MAV_COMP_ID_ONBOARD_COMPUTER),
                        share: ZenohNode | None = None) -> ZenohEndpoint:
    """The app's endpoint for ``zenoh/tcp/HOST:PORT`` with the ``[px4_zenoh]``
    settings (``share``: ride on that node's session instead, see ZenohNode)."""
    pz = cfg.px4_zenoh
    node = ZenohNode(mode=pz.mode, connect=[] if share else [parse_zenoh_url(url)], domain=pz.domain_id,
                     name="hexa app", share=share)
    try:
        return ZenohEndpoint(node, app_ids=app_ids, offboard_mode_rate_hz=pz.offboard_mode_rate_hz, name=url)
    except Exception:
        node.close()
        raise


def mismatch_of(ep) -> str:
    """The version-mismatch line of a zenoh endpoint ('' for none or another link)."""
    return getattr(ep, "version_mismatch", "") or ""

