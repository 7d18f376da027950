"""The autopilot's MAVLink front end, answering like PX4: links and their
streams, commands, the parameter protocol (PX4 types, bytewise int
encoding, PARAM_ERROR for unknown names), the mission protocol (an empty
mission), TIMESYNC, SYSTEM_TIME, PING, STATUSTEXT (split when long).

The offboard link is served from the event loop's reader, at once; a
ground station's link is polled by a task with a budget per round, so no
amount of GCS traffic can cost the control link a period.

sysid 1 / compid 1.  Commands: ARM_DISARM (400; in-air disarm only with
param2 = 21196), DO_SET_MODE (176, PX4 main/sub mode in param2/param3),
NAV_TAKEOFF (22), NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20),
SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510), REQUEST_MESSAGE
(512), REQUEST_AUTOPILOT_CAPABILITIES (520), GET_HOME_POSITION (410), as
COMMAND_LONG or COMMAND_INT; UNSUPPORTED for the rest.  A refusal comes with
a STATUSTEXT that says why.
"""
from __future__ import annotations

import asyncio
import math
import struct
import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from pymavlink.dialects.v20 import common as mav

from offboard.geometry import quat_is_valid, quat_to_rot, rot_to_euler
from offboard.mavlink import frames
from offboard.mavlink.codec import all_finite, px4_mode_of
from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.transports import Transport

from . import streams
from .commander import CRITICAL, SP_ACTUATOR, SP_ATTITUDE, SP_POSITION, WARNING, Mode, Result
from .params import INT32, ParamError

SYSID, COMPID = 1, 1
FORCE_DISARM_MAGIC = 21196
GCS_BUDGET_DATAGRAMS = 4        # per round of the GCS task ...
GCS_ROUND_S = 0.002             # ... every 2 ms: at most 2000 datagrams/s of GCS input are parsed (a GCS
                                # needs ~100/s; the rest waits in the socket buffer or is dropped by the kernel)

_SETPOINT_IDS = {mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: SP_ACTUATOR,
                 mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: SP_POSITION,
                 mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: SP_POSITION,
                 mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: SP_ATTITUDE}
_RESULT = {Result.ACCEPTED: mav.MAV_RESULT_ACCEPTED, Result.TEMPORARILY_REJECTED: mav.MAV_RESULT_TEMPORARILY_REJECTED,
           Result.DENIED: mav.MAV_RESULT_DENIED, Result.UNSUPPORTED: mav.MAV_RESULT_UNSUPPORTED,
           Result.FAILED: mav.MAV_RESULT_FAILED}
_SEVERITY = {"info": mav.MAV_SEVERITY_INFO, WARNING: mav.MAV_SEVERITY_WARNING, CRITICAL: mav.MAV_SEVERITY_CRITICAL}
_STATUSTEXT_LEN = 50
_FTP_NAK, _FTP_ERR_UNKNOWN_COMMAND = 129, 7


def encode_param_value(value, ptype: str) -> float:
    """PX4's bytewise encoding: an INT32's four bytes travel in the float field."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(raw: float, mav_type: int) -> float:
    if mav_type in (mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_UINT32, mav.MAV_PARAM_TYPE_INT16,
                    mav.MAV_PARAM_TYPE_UINT16, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_UINT8):
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def statustext_chunks(text: str, severity: int, msg_id: int) -> list:
    """STATUSTEXT messages for ``text``: one if it fits in 50 bytes, else
    chunks sharing ``msg_id`` (the last one shorter than 50 or empty)."""
    b = text.encode("utf-8", "replace")
    if len(b) <= _STATUSTEXT_LEN:
        return [mav.MAVLink_statustext_message(severity, b, 0, 0)]
    parts = [b[i:i + _STATUSTEXT_LEN] for i in range(0, len(b), _STATUSTEXT_LEN)]
    if len(parts[-1]) == _STATUSTEXT_LEN:
        parts.append(b"")
    return [mav.MAVLink_statustext_message(severity, p, msg_id, i) for i, p in enumerate(parts)]


@dataclass
class _LinkState:
    ep: MavlinkEndpoint
    kind: str
    interval_us: dict = field(default_factory=dict)    # msgid -> µs (absent: off)
    next_due: dict = field(default_factory=dict)       # msgid -> wall clock µs
    odom_every_step: bool = True                       # ODOMETRY at the control rate
    frames: bool = False                               # a MavlinkEndpoint: the compiled per-period frames


class MavlinkServer:
    """Every MAVLink link of one autopilot (``ap``: a ``vehicle.Autopilot``)."""

    def __init__(self, ap, signing_key: bytes | None = None):
        self.ap = ap
        self.signing_key = signing_key
        self.links: list[_LinkState] = []
        self.odom = streams.odometry_template()
        o = self.odom
        # what the compiled ODOMETRY frame carries besides the state: the template's
        self._odom_tail = (np.array(list(o.pose_covariance) + list(o.velocity_covariance), float), o.frame_id,
                           o.child_frame_id, o.reset_counter, o.estimator_type, o.quality)
        self._ctl = np.zeros(6)      # the rotor commands of the last command frame
        # the per-period frame kernels as machine code (_jit.compiled): every
        # endpoint's work buffer is of one type, so one decoder serves them all;
        # the ODOMETRY packer is bound at the first state (to the autopilot's fields)
        self._controls = frames.actuator_controls_kernel(self._ctl, frames.scratch())
        self._pack_odom = None
        self._next_due_wall = 0
        self._loop = None
        self._gcs_task = None
        self._text_id = 0
        self.gcs_rounds_full = 0      # rounds that hit the GCS budget (input was left for later)
        self.gcs_rounds = 0           # rounds of the GCS task
        self.gcs_datagrams = 0        # datagrams (reads) it served

    # ------------------------------------------------------------------
    def add_link(self, transport: Transport, kind: str = "onboard", name: str | None = None) -> MavlinkEndpoint:
        ep = MavlinkEndpoint(transport, SYSID, COMPID, signing_key=self.signing_key, name=name,
                             link_id=len(self.links))
        return self.add_endpoint(ep, kind)

    def add_endpoint(self, ep, kind: str = "onboard"):
        """Serve an endpoint that speaks in MAVLink messages (``send``,
        ``on_message``, ``counters``, ``warn``, ``attach``, ``close``): a
        MavlinkEndpoint, or a bridge that translates (``sitl.zenoh_bridge``)."""
        if kind not in streams.DEFAULT_STREAMS:
            raise ValueError(f"link kind {kind!r}: expected onboard or gcs")
        ls = _LinkState(ep, kind)
        ep.on_message = lambda m, ls=ls: self._on_message(ls, m)
        if isinstance(ep, MavlinkEndpoint):
            ep.reuse_messages = True     # _on_message keeps no per-period message past its call
            # the per-period command as a whole frame, decoded in one compiled call
            ep.take_frames(mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, partial(self._on_actuator_frame, ls))
            ls.frames = True
        for msgid, hz in streams.DEFAULT_STREAMS[kind].items():
            ls.interval_us[msgid] = self.ap.Ts * 1e6 if hz is None else 1e6 / hz
        ls.interval_us[mav.MAVLINK_MSG_ID_HEARTBEAT] = 1e6
        self._update_odom(ls)
        self.links.append(ls)
        if self._loop is not None:
            self._attach_one(ls)
        return ep

    @property
    def endpoints(self) -> list[MavlinkEndpoint]:
        return [ls.ep for ls in self.links]

    def attach(self, loop) -> None:
        self._loop = loop
        for ls in self.links:
            self._attach_one(ls)

    def _attach_one(self, ls: _LinkState) -> None:
        gcs = ls.kind == "gcs"
        if gcs:
            ls.ep.attach(self._loop, reader=False)
        else:
            ls.ep.attach(self._loop)
        if gcs and self._gcs_task is None:
            self._gcs_task = self._loop.create_task(self._serve_gcs())

    async def _serve_gcs(self) -> None:
        """Ground-station links: a few datagrams per round, after the control link."""
        while True:
            await asyncio.sleep(GCS_ROUND_S)
            self.gcs_rounds += 1
            for ls in self.links:
                if ls.kind == "gcs":
                    n = ls.ep.serve(GCS_BUDGET_DATAGRAMS)
                    self.gcs_datagrams += n
                    if n >= GCS_BUDGET_DATAGRAMS:
                        self.gcs_rounds_full += 1

    def close(self) -> None:
        if self._gcs_task is not None:
            self._gcs_task.cancel()
            self._gcs_task = None
        for ls in self.links:
            ls.ep.close()
        self._loop = None

    # ------------------------------------------------------------------
    # outgoing
    def send_heartbeats(self) -> None:
        hb = streams.heartbeat(self.ap)
        for ls in self.links:
            ls.ep.send(hb)

    def send_landed_state(self) -> None:
        """EXTENDED_SYS_STATE at once on every link when the land detector
        changes its mind (PX4 streams it; in lockstep a landing is over in
        less wall time than one stream period)."""
        msg = streams.build(self.ap, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        for ls in self.links:
            ls.ep.send(msg)

    def statustext(self, text: str, level: str = "info") -> None:
        self._text_id = self._text_id % 65535 + 1
        msgs = statustext_chunks(text, _SEVERITY.get(level, mav.MAV_SEVERITY_INFO), self._text_id)
        for ls in self.links:
            for m in msgs:
                ls.ep.send(m)

    def state_published(self) -> None:
        """A new state: ODOMETRY at the control rate goes now, then whatever is due."""
        tu = odom = None
        for ls in self.links:
            if ls.odom_every_step:
                if tu is None:
                    ap = self.ap
                    ap.odometry_stamp_us()                   # (frozen: a new sample, a new stamp)
                    tu = ap.last_state_us                    # the stamp an answer echoes (frozen: not now)
                if ls.frames:                                # a MAVLink endpoint: the compiled frame
                    pack = self._pack_odom
                    if pack is None:
                        pack = self._pack_odom = ls.ep.packer(frames.pack_odometry, tu, ap.odom_fields,
                                                              *self._odom_tail)
                    ls.ep.send_frame(pack, tu, ap.odom_fields, *self._odom_tail)
                else:
                    if odom is None:
                        odom = streams.odometry(ap, tu)
                    ls.ep.send(odom)
        self.service()

    def service(self) -> float:
        """Send what is due on every link; the seconds until the next is due.
        Streams other than per-step ODOMETRY run on the wall clock (a lockstep
        flight at 50x real time does not flood the link, and heartbeats keep
        their meaning for link-loss detection)."""
        wall = int(time.monotonic() * 1e6)
        if wall < self._next_due_wall:
            return (self._next_due_wall - wall) * 1e-6
        odom_id = mav.MAVLINK_MSG_ID_ODOMETRY
        running = self.ap.running
        nxt = wall + 50_000
        for ls in self.links:
            nd = ls.next_due
            for msgid, iv in ls.interval_us.items():
                if msgid == odom_id and ls.odom_every_step and running:
                    continue
                due = nd.get(msgid)
                if due is None or wall + 0.5 * iv >= due:
                    msg = streams.build(self.ap, msgid)
                    if msg is not None:
                        ls.ep.send(msg)
                        if msgid == odom_id:      # frozen: the state a lockstep answer may echo
                            self.ap.last_state_us = msg.time_usec
                    # keep the schedule (the average rate) unless hopelessly behind
                    due = wall + iv if due is None or due < wall - 3 * iv else due + iv
                    nd[msgid] = due
                nxt = min(nxt, due)
        self._next_due_wall = nxt - 200
        return max(0.0, (self._next_due_wall - wall) * 1e-6)

    # ------------------------------------------------------------------
    # incoming
    def _on_message(self, ls: _LinkState, m) -> None:
        mid = m.get_msgId()
        if mid in _SETPOINT_IDS:
            self._on_setpoint(ls, m, _SETPOINT_IDS[mid])
        elif mid in (mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT):
            if self._addressed(ls, m):
                self._on_command(ls, m)
        elif mid == mav.MAVLINK_MSG_ID_SET_MODE:
            if m.target_system == SYSID and (m.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                mode = streams.PX4_TO_MODE.get(self._px4_key(*px4_mode_of(m.custom_mode)))
                if mode is not None:
                    self.ap.commander.request_mode(mode, self.ap.now_us())
        elif mid in (mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                     mav.MAVLINK_MSG_ID_PARAM_SET):
            if self._addressed(ls, m):
                self._on_param(ls, m, mid)
        elif mid in (mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
                     mav.MAVLINK_MSG_ID_MISSION_COUNT):
            if self._addressed(ls, m):
                self._on_mission(ls, m, mid)
        elif mid == mav.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            if m.target_system in (0, SYSID) and m.target_component in (0, COMPID):
                self._ftp_nak(ls, m)
        elif mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            if m.tc1 == 0:          # a request: answer with our clock (ns)
                ls.ep.send(mav.MAVLink_timesync_message(self.ap.clock_ns(), m.ts1))
        elif mid == mav.MAVLINK_MSG_ID_PING:
            if m.target_system == 0 and m.target_component == 0:     # a request
                ls.ep.send(mav.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    @staticmethod
    def _px4_key(main: int, sub: int) -> tuple[int, int]:
        return main, (sub if main == 4 else 0)

    def _addressed(self, ls: _LinkState, m, broadcast_ok: bool = True) -> bool:
        ts, tc = m.target_system, m.target_component
        if (ts == SYSID or (broadcast_ok and ts == 0)) and (tc in (COMPID, 0)):
            return True
        ls.ep.counters.rx_wrong_target += 1
        ls.ep.warn("wrong target", "%s for %d/%d ignored (we are %d/%d)", m.get_type(), ts, tc, SYSID, COMPID)
        return False

    def _on_setpoint(self, ls: _LinkState, m, kind: int) -> None:
        if not self._addressed(ls, m, broadcast_ok=False):
            return
        ap, c = self.ap, ls.ep.counters
        if kind == SP_ACTUATOR:
            if m.group_mlx != 0:
                return
            ctl = m.controls[:6]
            if not all_finite(ctl) or min(ctl) < 0.0 or max(ctl) > 1.0:
                self._invalid_controls(ls, ctl)
                return
            # over zenoh only offboard_control_mode keeps the stream alive (PX4)
            self._actuator(ls, ctl, m.time_usec, getattr(m, "keeps_offboard_alive", True))
            return
        x = ap.x
        if kind == SP_POSITION:
            if m.get_msgId() != mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                c.rx_invalid += 1    # global setpoints: no GPS in this world
                return
            mask = m.type_mask
            use_pos = not (mask & 0b111)
            use_vel = not (mask & 0b111000)
            use_yaw = not (mask & 1024)
            vals = ([m.x, m.y, m.z] if use_pos else []) + ([m.vx, m.vy, m.vz] if use_vel else []) + ([m.yaw] if use_yaw else [])
            if not all_finite(vals):
                c.rx_invalid += 1
                ls.ep.warn("invalid setpoint", "non-finite position setpoint ignored")
                return
            prev = ap.nav.sp
            p = np.array([m.x, m.y, m.z]) if use_pos else (prev[0] if prev is not None else x[0:3].copy())
            vel = np.array([m.vx, m.vy, m.vz]) if use_vel else None
            yaw = float(m.yaw) if use_yaw else (prev[2] if prev is not None else rot_to_euler(quat_to_rot(x[3:7]))[2])
            ap.nav.position_setpoint(p, vel, yaw)
        elif kind == SP_ATTITUDE:
            if not all_finite(m.q) or not quat_is_valid(m.q):
                c.rx_invalid += 1
                ls.ep.warn("invalid setpoint", "attitude setpoint with a non-unit quaternion ignored")
                return
            if ap.nav.sp is None:
                ap.nav.position_setpoint(x[0:3].copy(), None, rot_to_euler(quat_to_rot(x[3:7]))[2])
            kind = SP_POSITION      # flown as a hold at the current position
        ap.setpoint(kind)

    def _on_actuator_frame(self, ls: _LinkState, frame) -> None:
        """SET_ACTUATOR_CONTROL_TARGET as a whole verified frame (the
        endpoint's fast path): as the message path, in one compiled decode."""
        ctl = self._ctl
        status, tu, group, ts, tc = self._controls(frame, ctl, ls.ep.frame_work)
        if ts != SYSID or tc not in (COMPID, 0):             # _addressed, no broadcast
            ls.ep.counters.rx_wrong_target += 1
            ls.ep.warn("wrong target", "%s for %d/%d ignored (we are %d/%d)", "SET_ACTUATOR_CONTROL_TARGET",
                       ts, tc, SYSID, COMPID)
            return
        if group != 0:
            return
        if status != frames.OK:
            self._invalid_controls(ls, ctl.tolist())
            return
        self._actuator(ls, ctl, tu, True)

    def _invalid_controls(self, ls: _LinkState, ctl) -> None:
        ls.ep.counters.rx_invalid += 1
        ls.ep.warn("invalid command", "rotor controls %s outside [0, 1] or not finite: ignored",
                   [round(v, 3) for v in ctl])

    def _actuator(self, ls: _LinkState, ctl, time_usec: int, keeps_offboard_alive: bool) -> None:
        what = self.ap.actuator_command(ctl, time_usec, keeps_offboard_alive=keeps_offboard_alive)
        if what == "duplicate":
            ls.ep.counters.rx_duplicate += 1
        elif what == "out of order":
            ls.ep.counters.rx_out_of_order += 1
            ls.ep.warn("out of order", "command for %d us after a later one: ignored", time_usec)

    # -- commands --------------------------------------------------------
    def _on_command(self, ls: _LinkState, m) -> None:
        ap = self.ap
        cmd = m.command
        now = ap.now_us()
        if m.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_INT:
            p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        else:
            p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        c = ap.commander
        reply = None
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
                res = Result.DENIED
            elif p[0] == 1.0:
                res = c.request_arm(now).result
            else:
                res = c.request_disarm(now, landed=ap.landed or ap.plant.on_ground,
                                       forced=p[1] == FORCE_DISARM_MAGIC).result
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not (int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) or not math.isfinite(p[1]):
                res = Result.DENIED
            else:
                sub = int(p[2]) if math.isfinite(p[2]) else 0
                mode = streams.PX4_TO_MODE.get(self._px4_key(int(p[1]), sub))
                res = Result.DENIED if mode is None else c.request_mode(mode, now).result
        elif cmd == mav.MAV_CMD_NAV_TAKEOFF:
            res = c.request_mode(Mode.AUTO_TAKEOFF, now).result
        elif cmd == mav.MAV_CMD_NAV_LAND:
            res = c.request_mode(Mode.AUTO_LAND, now).result
        elif cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res = c.request_mode(Mode.AUTO_RTL, now).result
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(ls, p[0], p[1])
        elif cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            msgid = int(p[0]) if math.isfinite(p[0]) else -1
            res = Result.ACCEPTED if msgid >= 0 else Result.DENIED
            if res is Result.ACCEPTED:
                iv = ls.interval_us.get(msgid)
                reply = mav.MAVLink_message_interval_message(msgid, -1 if iv is None else int(iv))
        elif cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                     mav.MAV_CMD_GET_HOME_POSITION):
            msgid = {mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                     mav.MAV_CMD_GET_HOME_POSITION: mav.MAVLINK_MSG_ID_HOME_POSITION}.get(
                cmd, int(p[0]) if math.isfinite(p[0]) else -1)
            reply = streams.build(ap, msgid) if msgid >= 0 else None
            res = Result.ACCEPTED if reply is not None else Result.DENIED
        else:
            res = Result.UNSUPPORTED
        ls.ep.send(mav.MAVLink_command_ack_message(cmd, _RESULT[res], 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if reply is not None:
            ls.ep.send(reply)
        if res is Result.ACCEPTED and cmd in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE):
            ap.command_accepted()

    def _set_interval(self, ls: _LinkState, msgid_f: float, interval_f: float) -> Result:
        if not (math.isfinite(msgid_f) and math.isfinite(interval_f)):
            return Result.DENIED
        msgid, iv = int(msgid_f), interval_f
        if msgid not in streams.STREAMABLE and msgid != mav.MAVLINK_MSG_ID_HEARTBEAT:
            return Result.DENIED
        Ts_us = self.ap.Ts * 1e6
        if iv < 0:
            ls.interval_us.pop(msgid, None)
        elif iv == 0:
            hz = streams.DEFAULT_STREAMS[ls.kind].get(msgid, 1.0)
            ls.interval_us[msgid] = Ts_us if hz is None else 1e6 / hz
        else:
            ls.interval_us[msgid] = max(float(iv), Ts_us * 0.999)   # never faster than the physics
        ls.next_due.pop(msgid, None)
        self._update_odom(ls)
        self._next_due_wall = 0
        return Result.ACCEPTED

    def _update_odom(self, ls: _LinkState) -> None:
        iv = ls.interval_us.get(mav.MAVLINK_MSG_ID_ODOMETRY)
        ls.odom_every_step = iv is not None and iv <= self.ap.Ts * 1e6 * 1.01

    # -- parameters ------------------------------------------------------
    def _param_value(self, name: str):
        params = self.ap.params
        s = params.spec(name)
        ptype = mav.MAV_PARAM_TYPE_INT32 if s.type == INT32 else mav.MAV_PARAM_TYPE_REAL32
        return mav.MAVLink_param_value_message(name.encode(), encode_param_value(params[name], s.type), ptype,
                                               len(params), params.index(name))

    def _param_error(self, ls, m, name: bytes, index: int, error: int):
        ls.ep.send(mav.MAVLink_param_error_message(m.get_srcSystem(), m.get_srcComponent(), name, index, error))

    def _on_param(self, ls: _LinkState, m, mid: int) -> None:
        params = self.ap.params
        if mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for name in params.names:
                ls.ep.send(self._param_value(name))
            return
        raw_id = m.param_id if isinstance(m.param_id, bytes) else str(m.param_id).encode()
        name = raw_id.split(b"\0")[0].decode("ascii", "replace")
        if mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if m.param_index >= 0:
                if m.param_index < len(params):
                    ls.ep.send(self._param_value(params.names[m.param_index]))
                else:
                    self._param_error(ls, m, b"", m.param_index, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            try:
                ls.ep.send(self._param_value(name))
            except ParamError:
                self._param_error(ls, m, raw_id[:16], -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        # PARAM_SET: answered by PARAM_VALUE with the value now in force
        try:
            params.spec(name)
        except ParamError:
            self._param_error(ls, m, raw_id[:16], -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        try:
            params.set(name, decode_param_value(m.param_value, m.param_type))
            self.ap._event(f"parameter {name} = {params[name]}")
        except ParamError as e:
            self.ap._event(str(e), WARNING)
            self._param_error(ls, m, raw_id[:16], params.index(name), mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
        ls.ep.send(self._param_value(name))

    # -- MAVLink FTP: none here; a NAK at once lets a client fall back ------
    def _ftp_nak(self, ls: _LinkState, m) -> None:
        req = bytes(m.payload[:12])
        if len(req) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", req)
        if opcode >= 128:          # an ACK/NAK from a client: nothing to answer
            return
        head = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0)
        payload = list(head + bytes((_FTP_ERR_UNKNOWN_COMMAND,))) + [0] * (251 - 13)
        ls.ep.send(mav.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), payload))

    # -- mission: this vehicle carries none --------------------------------
    def _on_mission(self, ls: _LinkState, m, mid: int) -> None:
        mtype = getattr(m, "mission_type", 0)
        to = (m.get_srcSystem(), m.get_srcComponent())
        if mid == mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            ls.ep.send(mav.MAVLink_mission_count_message(*to, 0, mtype))
        elif mid == mav.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            ls.ep.send(mav.MAVLink_mission_ack_message(*to, mav.MAV_MISSION_ACCEPTED, mtype))
        else:   # MISSION_COUNT: an upload
            ok = m.count == 0
            if not ok:
                self.ap._event("mission upload refused: this vehicle flies offboard only", WARNING)
            ls.ep.send(mav.MAVLink_mission_ack_message(*to, mav.MAV_MISSION_ACCEPTED if ok else mav.MAV_MISSION_UNSUPPORTED,
                                                       mtype))
