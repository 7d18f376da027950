"""The offboard app's link to PX4 over its zenoh bridge (layer 2, I/O).

``hexa fly --connect zenoh/tcp/HOST:7447``: :class:`ZenohAutopilotLink` is
the zenoh variant of ``offboard.app.link.AutopilotLink``, so the same flight
session, controller, watchdog and safe abort fly over either transport:

in (PX4 publishes)                  to the session
``/fmu/out/vehicle_odometry``       ``on_state(timestamp_sample, x, t_in)``, x validated (``convert``)
``/fmu/out/vehicle_status``         found / armed / in_offboard (nav_state 14) / mode_name, ``on_status``
``/fmu/out/vehicle_command_ack``    ``on_ack`` for the command it answers (addressed to us)
``/fmu/out/vehicle_land_detected``  ``landed``

from the session                    published as
``send_rotors``                     ``/fmu/in/actuator_motors`` (rotors 1..6, NaN beyond, timestamp_sample =
                                    the state's), after ``/fmu/in/offboard_control_mode`` (direct_actuator)
                                    every 1 / px4_zenoh.offboard_mode_rate_hz of state time
offboard / land / arm / disarm      ``/fmu/in/vehicle_command`` (DO_SET_MODE with PX4's custom mode, ARM_DISARM)
state rate                          answered here UNSUPPORTED: PX4's bridge publishes at PX4's rates
heartbeat                           nothing: our rmw_zenoh liveliness tokens say we are here

Bad input is counted as on MAVLink: payloads that do not decode
(``rx_bad_packets``), foreign frames, NaN/inf and non-unit quaternions
(``rx_invalid``); duplicates and reorders are the session's to count.  A
sample whose key carries another type hash is another PX4 message version:
one of a known PX4 release (``messages.RELEASES``) is decoded with that
release's definition; any other is refused, counted (``rx_version_mismatch``),
and ``version_mismatch`` holds one line naming topic and hashes, which the
session refuses to fly with.
"""
from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass

import numpy as np

from offboard.control.records import MEASURED, new as new_record
from pymavlink.dialects.v20 import common as mav

from ..app.link import (CMD_ARM, CMD_DISARM, CMD_LAND, CMD_OFFBOARD, CMD_STATE_RATE, LANDED_IN_AIR, LANDED_ON_GROUND,
                        RESULT_UNSUPPORTED, AutopilotLink)
from ..mavlink.codec import PX4_AUTO_LAND, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, px4_custom_mode, px4_mode_name, warm_kernels
from ..mavlink.links import LinkCounters, _RateLimitedLog
from . import convert as cv
from .messages import RELEASES, TOPICS, DecodeError, VersionMismatch, parse_entity_token, parse_key, peer_registry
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
        self.peer_releases: dict[str, str] = {}      # topic -> PX4 release whose definition the vehicle uses
        self._key_reg: dict = {}                     # key -> the registry that decodes it
        self.rx_time_ns = 0
        self.on_message = None

    def warn(self, kind: str, msg: str, *args) -> None:
        self.bad(kind, "%s: " + msg, self.name, *args)

    def _decode(self, topic: str, key: str, payload: bytes):
        """The message, or None (counted) for another version or a bad payload."""
        c = self.counters
        c.rx_bytes += len(payload)
        reg = self._key_reg.get(key)
        if reg is None:
            try:
                reg = peer_registry(self.reg, topic, parse_key(key).type_hash)
            except (DecodeError, VersionMismatch) as e:
                c.rx_version_mismatch += 1
                if not self.version_mismatch:
                    self.version_mismatch = str(e)
                    log.error("%s: %s", self.name, e)
                return None
            self._key_reg[key] = reg
            self.peer_releases[topic] = reg.release
            if reg is not self.reg:
                log.info("%s: %s comes in PX4 %s's definition (%s)", self.name, topic, reg.release,
                         RELEASES[reg.release][1])
        try:
            m = reg.decode(TOPIC_TYPES[topic], payload)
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


class ZenohAutopilotLink(_Translator, AutopilotLink):
    """The app's :class:`offboard.app.link.AutopilotLink` to PX4's zenoh bridge:
    PX4's /fmu/out topics in, /fmu/in topics out."""

    measures_state_age = True

    def __init__(self, node: ZenohNode, *, app_ids=(1, mav.MAV_COMP_ID_ONBOARD_COMPUTER),
                 offboard_mode_rate_hz: float = 10.0, name: str | None = None):
        AutopilotLink.__init__(self)
        _Translator.__init__(self, node, name or f"zenoh domain {node.domain}")
        self.app_ids = app_ids
        self.vehicle_ids = (1, 1)          # vehicle_status.system_id / component_id
        self.tap = None                    # no raw-link recording over zenoh
        self._ocm_period_us = 1e6 / float(offboard_mode_rate_hz)
        self._last_ocm_us = None
        self._nav_state = -1
        self._pending: dict[int, str] = {}     # VehicleCommand id -> session command awaiting its ACK
        self._x = new_record(MEASURED)     # the decoded fused state
        self._pub = {t: node.publisher(t) for t in APP_PUBLISHES}
        for t in APP_SUBSCRIBES:
            node.subscribe(t, lambda k, p, a, ns, t=t: self._on_sample(t, k, p, a, ns))
        node.declare_tokens(publishes=APP_PUBLISHES, subscribes=APP_SUBSCRIBES)
        r = self.reg
        self._motors = r.new("ActuatorMotors")
        self._ocm = r.new("OffboardControlMode", direct_actuator=True)
        self._cmd = r.new("VehicleCommand")

    def attach(self, loop) -> None:
        warm_kernels()                     # the state decode kernel, before the first state arrives
        super().attach(loop)

    # -- in ---------------------------------------------------------------------
    def _on_sample(self, topic: str, key: str, payload: bytes, att, rx_ns: int) -> None:
        m = self._decode(topic, key, payload)
        if m is None:
            return
        self.rx_time_ns = rx_ns
        if topic == "vehicle_odometry":
            x = self._x
            verdict = cv.state_from_odometry(m, x)
            if verdict != cv.OK:
                self.counters.rx_invalid += 1
                self.warn("invalid state", "vehicle_odometry at %d us with %s (pose frame %d, velocity frame %d) "
                          "dropped", m.timestamp_sample, cv.WHY[verdict], m.pose_frame, m.velocity_frame)
                return
            clock = self.state_clock
            if clock is not None and m.timestamp >= m.timestamp_sample:
                # PX4 stamps the publication and the sample, both its clock
                clock.on_age(float(m.timestamp - m.timestamp_sample), int(m.timestamp_sample))
            if self.on_state is not None:
                self.on_state(int(m.timestamp_sample), x, rx_ns)
        elif topic == "vehicle_status":
            self.vehicle_ids = (int(m.system_id) or 1, int(m.component_id) or 1)
            self._nav_state = nav = int(m.nav_state)
            armed = m.arming_state == cv.ARMING_STATE_ARMED
            main, sub = cv.mode_of_nav_state(nav)
            mode = px4_mode_name(px4_custom_mode(main, sub)) if (main, sub) != (0, 0) or nav == 0 else f"NAV_STATE({nav})"
            if not self.found:
                self.found = True
                self._got_event(f"autopilot {self.vehicle_ids[0]}/{self.vehicle_ids[1]} found on zenoh domain "
                                f"{self.node.domain}: {mode}, {'armed' if armed else 'disarmed'}")
            self.armed = armed
            self.in_offboard = nav == cv.NAV_OFFBOARD
            self.mode_name = mode
            self._got_status()
        elif topic == "vehicle_command_ack":
            if m.target_system not in (0, self.app_ids[0]) or m.target_component not in (0, self.app_ids[1]):
                self.counters.rx_wrong_target += 1
                return
            cmd = self._pending.get(int(m.command))
            if cmd is not None:
                self._got_ack(cmd, int(m.result))
        elif topic == "vehicle_land_detected":
            self.landed = LANDED_ON_GROUND if m.landed else LANDED_IN_AIR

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
                peer_registry(self.reg, topic, e.type_hash)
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
    def send_heartbeat(self) -> None:
        """Nothing to send: our liveliness tokens tell PX4's graph we are here."""

    def send_rotors(self, time_usec: int, cmd) -> None:
        """offboard_control_mode (direct_actuator) at its rate in the time of the
        states the commands answer (lockstep: sim time), with every command
        primed before OFFBOARD (``time_usec`` 0: PX4 wants > 1 s of that stream
        and a late first sample must not eat the margin), then actuator_motors
        with timestamp_sample = the state's time."""
        now_us = time.monotonic_ns() // 1000
        if time_usec:
            due = (self._last_ocm_us is None or time_usec - self._last_ocm_us >= self._ocm_period_us
                   or time_usec < self._last_ocm_us)
        else:
            due = True
        if due:
            self._ocm.timestamp = now_us
            self._publish(self._pub["offboard_control_mode"], "OffboardControlMode", self._ocm)
            if time_usec:
                self._last_ocm_us = time_usec
        m = self._motors
        cv.fill_motors(m, cmd, now_us, time_usec)
        self._publish(self._pub["actuator_motors"], "ActuatorMotors", m)

    def _send_command(self, cmd: str, attempt: int, params: tuple) -> None:
        if cmd == CMD_STATE_RATE:           # PX4's bridge publishes at PX4's own rates
            loop = self.node._loop
            if loop is not None:
                loop.call_soon(self._got_ack, cmd, RESULT_UNSUPPORTED)
            return
        cid, p = _VEHICLE_COMMANDS[cmd]
        c = self._cmd
        c.timestamp = time.monotonic_ns() // 1000
        p = list(p) + [float("nan")] * (7 - len(p))
        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7 = p
        c.command = cid
        c.target_system, c.target_component = self.vehicle_ids
        c.source_system, c.source_component = self.app_ids
        c.confirmation = attempt & 0xFF
        c.from_external = True
        self._pending[cid] = cmd
        self._publish(self._pub["vehicle_command"], "VehicleCommand", c)


# session command -> (VehicleCommand id, params): PX4 commander's DO_SET_MODE
# takes the custom main/sub mode as MAVLink's does
_VEHICLE_COMMANDS = {
    CMD_OFFBOARD: (mav.MAV_CMD_DO_SET_MODE, (1.0, float(PX4_MAIN_OFFBOARD), 0.0)),
    CMD_LAND: (mav.MAV_CMD_DO_SET_MODE, (1.0, float(PX4_MAIN_AUTO), float(PX4_AUTO_LAND))),
    CMD_ARM: (mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0)),
    CMD_DISARM: (mav.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0)),
}


def open_zenoh_link(url: str, cfg, *, app_ids=(1, mav.MAV_COMP_ID_ONBOARD_COMPUTER),
                    share: ZenohNode | None = None) -> ZenohAutopilotLink:
    """The app's endpoint for ``zenoh/tcp/HOST:PORT`` with the ``[px4_zenoh]``
    settings (``share``: ride on that node's session instead, see ZenohNode)."""
    pz = cfg.px4_zenoh
    node = ZenohNode(mode=pz.mode, connect=[] if share else [parse_zenoh_url(url)], domain=pz.domain_id,
                     name="hexa app", share=share)
    try:
        return ZenohAutopilotLink(node, app_ids=app_ids, offboard_mode_rate_hz=pz.offboard_mode_rate_hz, name=url)
    except Exception:
        node.close()
        raise



