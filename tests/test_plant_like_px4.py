"""The plant answers a ground station the way PX4 does (measured against a
PX4 SITL, issue 14): a pymavlink GCS session on the GCS link doing what
MAVProxy does -- fetch every parameter, ``wp list``, TIMESYNC, PING,
SYSTEM_TIME -- and PX4's boot mode, refusal points, heartbeat bits,
capability bits, default streams and split STATUSTEXTs."""
from __future__ import annotations

import asyncio
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.config import load_config
from offboard.mavlink.codec import CAP_SET_ACTUATOR_TARGET, px4_mode_of, px4_version_of
from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.transports import UdpTransport
from offboard.mission import load_scenario
from sitl.autopilot import Autopilot
from sitl.autopilot.mavlink_server import statustext_chunks

pytestmark = pytest.mark.timeout(60)


class Gcs:
    """A ground station on the plant's GCS link (pymavlink, our endpoint)."""

    def __init__(self, ap: Autopilot):
        self.t = UdpTransport(("127.0.0.1", 0))
        plant_t = UdpTransport(("127.0.0.1", 0), self.t.local)
        ap.add_link(plant_t, "gcs", name="gcs")
        self.plant_addr = plant_t.local
        self.t.remote = self.plant_addr
        self.ep = MavlinkEndpoint(self.t, 255, 190)
        self.got: list = []
        self.t0 = time.monotonic()

    def send(self, msg):
        self.ep.send(msg)

    def cmd(self, command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p))

    async def wait(self, pred, timeout=2.0):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            self.got += self.ep.poll()
            for m in self.got:
                if pred(m):
                    return m
            await asyncio.sleep(0.005)
        return None

    async def collect(self, s):
        t_end = time.monotonic() + s
        start = len(self.got)
        while time.monotonic() < t_end:
            self.got += self.ep.poll()
            await asyncio.sleep(0.005)
        return self.got[start:]

    def ack(self, command):
        return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command

    def clear(self):
        self.got = []


def _session(body, scenario="paper-experiment", **kw):
    async def go():
        ap = Autopilot(load_config(), load_scenario(scenario), lockstep=False, **kw)
        gcs = Gcs(ap)
        task = asyncio.get_running_loop().create_task(ap.run())
        try:
            gcs.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            return await body(ap, gcs)
        finally:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
            gcs.ep.close()
    return asyncio.run(go())


def test_a_gcs_fetches_every_parameter_with_px4_types_and_bytewise_ints():
    async def body(ap, gcs):
        await gcs.wait(lambda m: m.get_type() == "HEARTBEAT")
        gcs.send(mav.MAVLink_param_request_list_message(1, 1))
        await gcs.collect(0.5)
        values = {m.param_id: m for m in gcs.got if m.get_type() == "PARAM_VALUE"}
        gcs.clear()
        gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
        err = await gcs.wait(lambda m: m.get_type() == "PARAM_ERROR")
        gcs.send(mav.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0],
                                               mav.MAV_PARAM_TYPE_INT32))
        echo = await gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OBL_RC_ACT")
        return values, err, echo, ap
    values, err, echo, ap = _session(body)
    assert len(values) == len(ap.params) and {m.param_count for m in values.values()} == {len(ap.params)}
    assert sorted(m.param_index for m in values.values()) == list(range(len(ap.params)))
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_DLL_ACT", "MAV_TYPE", "MAV_SYS_ID", "SYS_AUTOSTART"):
        assert name in values
    mt = values["MAV_TYPE"]
    assert mt.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", mt.param_value))[0] == 13       # bytewise, as PX4
    lt = values["COM_OF_LOSS_T"]
    assert lt.param_type == mav.MAV_PARAM_TYPE_REAL32
    assert lt.param_value == pytest.approx(load_config().link.offboard_timeout_s)
    assert err is not None and err.param_id == "NO_SUCH_PARAM" and err.error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert echo is not None and struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    assert ap.commander.params.offboard_loss_action == 4


def test_wp_list_gets_an_empty_mission_and_timesync_ping_and_system_time_are_answered():
    async def body(ap, gcs):
        out = {}
        gcs.send(mav.MAVLink_mission_request_list_message(1, 1, mav.MAV_MISSION_TYPE_MISSION))
        out["count"] = await gcs.wait(lambda m: m.get_type() == "MISSION_COUNT")
        gcs.send(mav.MAVLink_timesync_message(0, 123456789))
        out["ts_reply"] = await gcs.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789)
        gcs.send(mav.MAVLink_ping_message(42, 7, 0, 0))
        out["ping"] = await gcs.wait(lambda m: m.get_type() == "PING" and m.seq == 7)
        gcs.clear()
        got = await gcs.collect(1.05)
        out["ts_requests"] = [m for m in got if m.get_type() == "TIMESYNC" and m.tc1 == 0]
        out["system_time"] = [m for m in got if m.get_type() == "SYSTEM_TIME"]
        return out
    out = _session(body)
    assert out["count"] is not None and out["count"].count == 0
    r = out["ts_reply"]
    assert r is not None and r.tc1 > 0
    p = out["ping"]
    assert p is not None and p.time_usec == 42 and (p.target_system, p.target_component) == (255, 190)
    assert 8 <= len(out["ts_requests"]) <= 12                   # PX4 sends its own TIMESYNC at 10 Hz
    assert out["system_time"] and abs(out["system_time"][-1].time_unix_usec / 1e6 - time.time()) < 5


def test_boot_mode_refusal_points_and_heartbeat_bits_are_px4s():
    async def body(ap, gcs):
        out = {}
        out["boot"] = await gcs.wait(lambda m: m.get_type() == "HEARTBEAT")
        # OFFBOARD while disarmed: accepted (the user intended mode) ...
        gcs.cmd(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        out["offboard_ack"] = await gcs.wait(gcs.ack(mav.MAV_CMD_DO_SET_MODE))
        gcs.clear()
        out["uninit"] = await gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and px4_mode_of(m.custom_mode)[0] == 6)
        # ... and refused at ARM, with the reason in a STATUSTEXT
        gcs.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["arm_ack"] = await gcs.wait(gcs.ack(mav.MAV_CMD_COMPONENT_ARM_DISARM))
        out["why"] = await gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and "Arming denied" in m.text)
        # HOLD can arm: STANDBY, then armed with AUTO in the base mode
        gcs.cmd(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
        await gcs.wait(gcs.ack(mav.MAV_CMD_DO_SET_MODE))
        gcs.clear()
        out["standby"] = await gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and px4_mode_of(m.custom_mode) == (4, 3))
        # take-off (22) from Hold, then land (21): both accepted as PX4 does
        gcs.cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["arm_hold"] = await gcs.wait(gcs.ack(mav.MAV_CMD_COMPONENT_ARM_DISARM))
        gcs.clear()
        gcs.cmd(mav.MAV_CMD_NAV_TAKEOFF)
        out["takeoff"] = await gcs.wait(gcs.ack(mav.MAV_CMD_NAV_TAKEOFF))
        out["airborne"] = await gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and px4_mode_of(m.custom_mode) == (4, 2))
        t_end = time.monotonic() + 6.0
        while ap.plant.pos[2] > -0.5 and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        out["z_takeoff"] = float(ap.plant.pos[2])
        gcs.cmd(mav.MAV_CMD_NAV_LAND)
        out["land"] = await gcs.wait(gcs.ack(mav.MAV_CMD_NAV_LAND))
        out["land_hb"] = await gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and px4_mode_of(m.custom_mode) == (4, 6))
        return out
    out = _session(body)
    b = out["boot"]
    assert px4_mode_of(b.custom_mode) == (4, 3)                                  # Hold
    assert b.base_mode & mav.MAV_MODE_FLAG_AUTO_ENABLED and b.system_status == mav.MAV_STATE_STANDBY
    assert out["offboard_ack"].result == mav.MAV_RESULT_ACCEPTED
    u = out["uninit"]
    assert u.system_status == mav.MAV_STATE_UNINIT and u.base_mode & mav.MAV_MODE_FLAG_AUTO_ENABLED
    assert out["arm_ack"].result == mav.MAV_RESULT_DENIED
    assert out["why"] is not None and "offboard" in out["why"].text
    assert out["standby"].system_status == mav.MAV_STATE_STANDBY
    assert out["arm_hold"].result == mav.MAV_RESULT_ACCEPTED
    assert out["takeoff"].result == mav.MAV_RESULT_ACCEPTED and out["airborne"] is not None
    a = out["airborne"]
    assert a.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and a.system_status == mav.MAV_STATE_ACTIVE
    assert out["z_takeoff"] <= -0.5                                              # it climbed (NED)
    assert out["land"].result == mav.MAV_RESULT_ACCEPTED and out["land_hb"] is not None


def test_capabilities_home_and_message_interval_requests_are_answered():
    async def body(ap, gcs):
        out = {}
        for name, cmd in (("caps", mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES), ("home", mav.MAV_CMD_GET_HOME_POSITION)):
            gcs.cmd(cmd, 1)
            out[name] = await gcs.wait(gcs.ack(cmd))
        out["version"] = await gcs.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")
        out["home_pos"] = await gcs.wait(lambda m: m.get_type() == "HOME_POSITION")
        gcs.cmd(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE)
        out["interval_ack"] = await gcs.wait(gcs.ack(mav.MAV_CMD_GET_MESSAGE_INTERVAL))
        out["interval"] = await gcs.wait(lambda m: m.get_type() == "MESSAGE_INTERVAL")
        return out
    out = _session(body)
    assert out["caps"].result == out["home"].result == out["interval_ack"].result == mav.MAV_RESULT_ACCEPTED
    v = out["version"]
    assert px4_version_of(v.flight_sw_version) == (1, 13, 3)
    for bit in (CAP_SET_ACTUATOR_TARGET, mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT):
        assert v.capabilities & bit
    assert out["home_pos"] is not None
    assert out["interval"].message_id == mav.MAVLINK_MSG_ID_ATTITUDE and out["interval"].interval_us > 0


def test_the_gcs_link_carries_the_streams_a_ground_station_shows_and_no_odometry():
    async def body(ap, gcs):
        await gcs.wait(lambda m: m.get_type() == "HEARTBEAT")
        gcs.clear()
        return {m.get_type() for m in await gcs.collect(2.2)}
    kinds = _session(body)
    for t in ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD",
              "BATTERY_STATUS", "HOME_POSITION", "SERVO_OUTPUT_RAW", "EXTENDED_SYS_STATE"):
        assert t in kinds, t
    assert "ODOMETRY" not in kinds


def test_long_statustexts_are_split_in_chunks_a_gcs_reassembles():
    text = "Arming denied: offboard signal lost (no setpoint stream > 2 Hz for > 1 s) -- " * 2
    chunks = statustext_chunks(text, mav.MAV_SEVERITY_WARNING, 17)
    assert len(chunks) == 4 and {c.id for c in chunks} == {17} and [c.chunk_seq for c in chunks] == [0, 1, 2, 3]
    assert b"".join(c.text if isinstance(c.text, bytes) else c.text.encode() for c in chunks).decode() == text
    assert len(statustext_chunks("x" * 100, 4, 3)) == 3            # exactly 2 x 50: an empty last chunk ends it
    assert len(statustext_chunks("short", 4, 3)) == 1 and statustext_chunks("short", 4, 3)[0].id == 0
