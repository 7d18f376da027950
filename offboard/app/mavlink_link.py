"""The app's link to a PX4 autopilot over MAVLink (PX4 up to v1.13: rotor
commands as SET_ACTUATOR_CONTROL_TARGET).

Decodes what the session needs (ODOMETRY as the fused state, HEARTBEAT,
COMMAND_ACK, EXTENDED_SYS_STATE, STATUSTEXT) from the autopilot it found
first, and maps the session's vehicle commands onto COMMAND_LONG.  TIMESYNC:
our requests carry ``ts1`` = our perf_counter ns; the autopilot's answer
(``tc1`` = its clock, ns; PX4 answers every request) goes to the session's
state clock, which relates it to the latest ODOMETRY (``time_usec`` = the
estimate's sample time) for the fused state's age.
"""
from __future__ import annotations

import asyncio
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from offboard.control.records import MEASURED, new as new_record
from offboard.mavlink.codec import (CAP_SET_ACTUATOR_TARGET, PX4_AUTO_LAND, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD,
                                    WHY, px4_mode_name, px4_version_of)
from offboard.mavlink import frames
from offboard.mavlink.links import MavlinkEndpoint

from .link import CMD_ARM, CMD_DISARM, CMD_LAND, CMD_OFFBOARD, CMD_STATE_RATE, LANDED_IN_AIR, LANDED_ON_GROUND, \
    LANDED_UNKNOWN, AutopilotLink

APP_SYSID, APP_COMPID = 1, mav.MAV_COMP_ID_ONBOARD_COMPUTER

# session command -> (MAVLink command id, fixed params)
_COMMANDS = {
    CMD_STATE_RATE: mav.MAV_CMD_SET_MESSAGE_INTERVAL,
    CMD_OFFBOARD: mav.MAV_CMD_DO_SET_MODE,
    CMD_LAND: mav.MAV_CMD_DO_SET_MODE,
    CMD_ARM: mav.MAV_CMD_COMPONENT_ARM_DISARM,
    CMD_DISARM: mav.MAV_CMD_COMPONENT_ARM_DISARM,
}


class MavlinkAutopilotLink(AutopilotLink):
    """:class:`AutopilotLink` over a :class:`MavlinkEndpoint`."""

    measures_state_age = True

    def __init__(self, endpoint: MavlinkEndpoint):
        super().__init__()
        self.ep = endpoint
        self.name = endpoint.name
        self.counters = endpoint.counters
        self.target = None                 # (sysid, compid) of the autopilot
        self.custom_mode = 0
        self._x = new_record(MEASURED)     # the decoded fused state
        self._act = mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8)
        # the per-period frame kernels as machine code (_jit.compiled): the state's
        # decoder, bound at attach; the command's packer, for the array it was bound to
        self._odom_state = None
        self._pack_rotors = self._rotors_bound = None
        self._pending: dict[int, str] = {}     # MAVLink command id -> session command awaiting its ACK
        self.autopilot_type = None
        self._chunks: dict[int, list] = {}
        self.version = None                    # AUTOPILOT_VERSION, once it came
        self._version_seen = None
        self._ts_pending: dict[int, None] = {}     # ts1 of our TIMESYNC requests awaiting an answer

    @property
    def rx_stamp_ns(self) -> int:
        return self.ep.rx_stamp_ns

    @rx_stamp_ns.setter
    def rx_stamp_ns(self, v) -> None:
        pass                                   # the endpoint keeps it

    async def check_autopilot(self) -> str:
        """PX4 up to v1.13 with the actuator-target capability takes
        SET_ACTUATOR_CONTROL_TARGET; v1.14+ ignores it (its mixers are gone)."""
        if self.autopilot_type != mav.MAV_AUTOPILOT_PX4:
            return (f"the autopilot is not PX4 (MAV_AUTOPILOT {self.autopilot_type}): its handling of "
                    "SET_ACTUATOR_CONTROL_TARGET is unknown, refusing to stream rotor commands")
        self._version_seen = asyncio.Event()
        ts, tc = self.target
        for attempt in range(4):
            if self.version is not None:
                break
            self.ep.send(mav.MAVLink_command_long_message(ts, tc, mav.MAV_CMD_REQUEST_MESSAGE, attempt,
                                                          float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                                                          *[float("nan")] * 6))
            try:
                await asyncio.wait_for(self._version_seen.wait(), 0.5)
            except asyncio.TimeoutError:
                pass
        v = self.version
        if v is None:
            return "the autopilot did not say which PX4 it is (no AUTOPILOT_VERSION): refusing to stream rotor commands"
        ver = px4_version_of(v.flight_sw_version)
        where = "fly it over PX4's zenoh bridge instead: hexa fly --connect zenoh/tcp/HOST:PORT (offboard/px4_zenoh/README.md)"
        if ver >= (1, 14, 0):
            return (f"PX4 v{ver[0]}.{ver[1]}.{ver[2]} ignores SET_ACTUATOR_CONTROL_TARGET (removed in v1.14): {where}")
        if not v.capabilities & CAP_SET_ACTUATOR_TARGET:
            return (f"PX4 v{ver[0]}.{ver[1]}.{ver[2]} does not advertise the actuator-target capability "
                    f"(AUTOPILOT_VERSION.capabilities {v.capabilities:#x}): {where}")
        return ""

    @property
    def tap(self):
        return self.ep.tap

    @tap.setter
    def tap(self, fn) -> None:
        self.ep.tap = fn

    def attach(self, loop) -> None:
        frames.warm_kernels()                  # the frame kernels, before the first state arrives
        self._odom_state = frames.odometry_state_kernel(self._x, self.ep.frame_work)
        self.ep.on_message = self._on_message
        self.ep.reuse_messages = True          # _on_message keeps no per-period message past its call
        # the per-period state as a whole frame, decoded in one compiled call
        self.ep.take_frames(mav.MAVLINK_MSG_ID_ODOMETRY, self._on_odometry_frame)
        self.ep.attach(loop)

    def detach(self) -> None:
        self.ep.on_message = None
        self.ep.take_frames(mav.MAVLINK_MSG_ID_ODOMETRY, None)

    def close(self) -> None:
        self.ep.close()

    def warn(self, kind: str, msg: str, *args) -> None:
        self.ep.warn(kind, msg, *args)

    # -- outgoing ----------------------------------------------------------
    def send_rotors(self, time_usec: int, cmd: np.ndarray) -> None:
        a = self._act
        if cmd is not self._rotors_bound:          # (the session hands the same array every period)
            self._rotors_bound = cmd
            self._pack_rotors = self.ep.packer(frames.pack_actuator, time_usec, cmd, 0, a.target_system,
                                               a.target_component)
        self.ep.send_frame(self._pack_rotors, time_usec, cmd, 0, a.target_system, a.target_component)

    def request_timesync(self) -> None:
        ts1 = time.perf_counter_ns()
        pend = self._ts_pending
        pend[ts1] = None
        if len(pend) > 8:                      # unanswered ones are forgotten
            del pend[next(iter(pend))]
        self.ep.send(mav.MAVLink_timesync_message(0, ts1))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0 or not self._from_target(m):
            return                             # the autopilot's own request, or not ours to judge
        if m.ts1 not in self._ts_pending:
            return                             # an answer to someone else's request
        del self._ts_pending[m.ts1]
        clock = self.state_clock
        if clock is not None:
            clock.on_timesync(int(m.ts1), self.ep.rx_time_ns, int(m.tc1))

    def send_heartbeat(self) -> None:
        self.ep.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                                   0, 0, mav.MAV_STATE_ACTIVE, 3))

    def _send_command(self, cmd: str, attempt: int, params: tuple) -> None:
        mid = _COMMANDS[cmd]
        if cmd == CMD_STATE_RATE:
            p = [mav.MAVLINK_MSG_ID_ODOMETRY, 1e6 / params[0]]
        elif cmd == CMD_OFFBOARD:
            p = [mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0]
        elif cmd == CMD_LAND:
            p = [mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_AUTO, PX4_AUTO_LAND]
        elif cmd == CMD_ARM:
            p = [1.0, 0.0]
        else:
            p = [0.0, 0.0]
        p = [float(v) for v in p] + [float("nan")] * (7 - len(p))
        self._pending[mid] = cmd
        ts, tc = self.target
        self.ep.send(mav.MAVLink_command_long_message(ts, tc, mid, attempt, *p))

    # -- incoming ------------------------------------------------------------
    def _on_message(self, m) -> None:
        mid = m.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_ODOMETRY:
            self._on_odometry(m)
        elif mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self._on_heartbeat(m)
        elif mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            self._on_timesync(m)
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            self._on_ack(m)
        elif mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if self._from_target(m):
                ls = m.landed_state
                landed = (LANDED_ON_GROUND if ls == mav.MAV_LANDED_STATE_ON_GROUND else
                          LANDED_UNKNOWN if ls == mav.MAV_LANDED_STATE_UNDEFINED else LANDED_IN_AIR)
                if landed != self.landed:
                    self.landed = landed
                    self._got_status()
        elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            if self._from_target(m):
                self._on_statustext(m)
        elif mid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            if self._from_target(m):
                self.version = m
                if self._version_seen is not None:
                    self._version_seen.set()

    def _on_statustext(self, m) -> None:
        """STATUSTEXT, reassembled when the autopilot split it (same id, chunk_seq 0, 1, ...)."""
        text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        mid = getattr(m, "id", 0) or 0
        if not mid:
            self._got_text(text)
            return
        parts = self._chunks.setdefault(mid, [])
        parts.append(text)
        if len(text.encode()) < 50:                # the last chunk
            del self._chunks[mid]
            self._got_text("".join(parts))
        elif len(self._chunks) > 16:
            self._chunks.clear()

    def _from_target(self, m) -> bool:
        return self.target is not None and m.get_srcSystem() == self.target[0] and m.get_srcComponent() == self.target[1]

    def _on_heartbeat(self, m) -> None:
        if m.autopilot == mav.MAV_AUTOPILOT_INVALID:
            return                                   # another companion or a GCS
        armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.target is None:
            self.target = (m.get_srcSystem(), m.get_srcComponent())
            self._act.target_system, self._act.target_component = self.target
            self.found = True
            self._got_event(f"autopilot {self.target[0]}/{self.target[1]} found: {px4_mode_name(m.custom_mode)}, "
                            f"{'armed' if armed else 'disarmed'}")
        elif not self._from_target(m):
            return
        self.autopilot_type = m.autopilot
        self.armed, self.custom_mode = armed, m.custom_mode
        self.in_offboard = ((m.custom_mode >> 16) & 0xFF) == PX4_MAIN_OFFBOARD
        self.mode_name = px4_mode_name(m.custom_mode)
        self._got_status()

    def _on_ack(self, m) -> None:
        if not self._from_target(m):
            return
        if m.target_system not in (0, APP_SYSID) or m.target_component not in (0, APP_COMPID):
            self.counters.rx_wrong_target += 1
            return
        cmd = self._pending.get(m.command)
        if cmd is not None:
            self._got_ack(cmd, m.result)

    def _on_odometry_frame(self, frame) -> None:
        """ODOMETRY as a whole verified frame (the endpoint's fast path): as
        ``_on_odometry``, in one compiled decode."""
        tg = self.target
        if tg is None or frame[5] != tg[0] or frame[6] != tg[1]:      # _from_target, every period
            if tg is not None:
                self.counters.rx_wrong_target += 1
            return
        x = self._x
        status, tu = self._odom_state(frame, x, self.ep.frame_work, frames.QUAT_TOL)
        if status != frames.OK:
            self.counters.rx_invalid += 1
            self.ep.warn("invalid state", "ODOMETRY at %d us with %s dropped", tu, WHY[status])
            return
        if self.on_state is not None:
            self.on_state(tu, x, self.ep.rx_time_ns)

    def _on_odometry(self, m) -> None:
        """ODOMETRY as a message object (a signed link, or a datagram of
        several frames): its frame (ODOMETRY is MAVLink 2 only) through the
        same decode."""
        self._on_odometry_frame(bytes(m.get_msgbuf()))
