"""Both ends of the zenoh bridge translate exactly, and bad input is counted, not believed."""
from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.mavlink.codec import PX4_AUTO_LAND, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, px4_custom_mode
from offboard.px4_zenoh import convert as cv
from offboard.px4_zenoh.link import ZenohEndpoint, parse_zenoh_url
from offboard.px4_zenoh.messages import OBSERVED_HASHES, entity_token, registry
from offboard.px4_zenoh.node import ZenohLinkError, ZenohNode

REG = registry()


@pytest.fixture()
def node():
    n = ZenohNode(mode="peer", name="test")      # no listen, no connect: an island
    yield n
    n.close()


def _other_hash_key(topic):
    return REG.key(topic).rsplit("/", 1)[0] + "/RIHS01_" + "ab" * 32


def test_the_app_endpoint_hands_px4_topics_to_the_app_as_mavlink_messages(node):
    ep = ZenohEndpoint(node)
    got = []
    ep.on_message = got.append
    st = REG.new("VehicleStatus", nav_state=cv.NAV_OFFBOARD, arming_state=cv.ARMING_STATE_ARMED, system_id=1,
                 component_id=1)
    ep._on_sample("vehicle_status", REG.key("vehicle_status"), REG.encode_like_px4("VehicleStatus", st), None, 1)
    hb = got[-1]
    assert hb.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == px4_custom_mode(PX4_MAIN_OFFBOARD) and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    od = REG.new("VehicleOdometry", timestamp=99, timestamp_sample=42, pose_frame=1, velocity_frame=3,
                 position=np.float32([1, 2, 3]), q=np.float32([1, 0, 0, 0]), velocity=np.float32([4, 5, 6]),
                 angular_velocity=np.float32([7, 8, 9]))
    ep._on_sample("vehicle_odometry", REG.key("vehicle_odometry"), REG.encode_like_px4("VehicleOdometry", od), None, 2)
    o = got[-1]
    assert o.get_msgId() == mav.MAVLINK_MSG_ID_ODOMETRY and o.time_usec == 42          # timestamp_sample
    assert (o.x, o.y, o.z, o.vx, o.yawspeed) == (1.0, 2.0, 3.0, 4.0, 9.0) and o.child_frame_id == mav.MAV_FRAME_BODY_FRD
    ack = REG.new("VehicleCommandAck", command=400, result=0, target_system=1, target_component=191)
    ep._on_sample("vehicle_command_ack", REG.key("vehicle_command_ack"), REG.encode("VehicleCommandAck", ack), None, 3)
    assert (got[-1].command, got[-1].result, got[-1].target_component) == (400, 0, 191)
    st.nav_state = cv.nav_state_of(PX4_MAIN_AUTO, PX4_AUTO_LAND)
    ep._on_sample("vehicle_status", REG.key("vehicle_status"), REG.encode("VehicleStatus", st), None, 4)
    ld = REG.new("VehicleLandDetected", landed=False)
    ep._on_sample("vehicle_land_detected", REG.key("vehicle_land_detected"), REG.encode("VehicleLandDetected", ld), None, 5)
    assert got[-1].landed_state == mav.MAV_LANDED_STATE_LANDING
    ld.landed = True
    ep._on_sample("vehicle_land_detected", REG.key("vehicle_land_detected"), REG.encode("VehicleLandDetected", ld), None, 6)
    assert got[-1].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert ep.counters.rx_packets == 6 and ep.counters.bad_total() == 0


def test_garbage_foreign_frames_and_other_versions_never_reach_the_app(node):
    ep = ZenohEndpoint(node)
    got = []
    ep.on_message = got.append
    good = REG.encode("VehicleOdometry", REG.new("VehicleOdometry", pose_frame=1, velocity_frame=1,
                                                   q=np.float32([1, 0, 0, 0])))
    k = REG.key("vehicle_odometry")
    for bad in (b"", good[:30], b"\x00\x03\x00\x00" + good[4:]):
        ep._on_sample("vehicle_odometry", k, bad, None, 1)
    assert ep.counters.rx_bad_packets == 3
    frd = REG.encode("VehicleOdometry", REG.new("VehicleOdometry", pose_frame=2, velocity_frame=1))
    ep._on_sample("vehicle_odometry", k, frd, None, 1)
    assert ep.counters.rx_invalid == 1
    ep._on_sample("vehicle_odometry", _other_hash_key("vehicle_odometry"), good, None, 1)
    assert ep.counters.rx_version_mismatch == 1
    assert "vehicle_odometry" in ep.version_mismatch and "RIHS01_abab" in ep.version_mismatch
    assert OBSERVED_HASHES["VehicleOdometry"] in ep.version_mismatch
    assert got == []
    ep._on_sample("vehicle_odometry", k, good, None, 1)
    assert len(got) == 1


def test_rotor_commands_go_out_as_actuator_motors_with_the_state_time_and_nan_beyond_six(node):
    ep = ZenohEndpoint(node, offboard_mode_rate_hz=10.0)
    sent = []
    ep._publish = lambda pub, typ, msg, trailing_like_px4=False: sent.append((typ, REG.decode(typ, REG.encode(typ, msg)))) or True
    act = mav.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.0, 0.0])
    for k in range(60):                                   # 60 states at 250 Hz = 0.24 s
        act.time_usec = 1_000_000 + 4000 * k
        ep.send(act)
    motors = [m for t, m in sent if t == "ActuatorMotors"]
    ocm = [m for t, m in sent if t == "OffboardControlMode"]
    assert len(motors) == 60 and motors[-1].timestamp_sample == 1_000_000 + 4000 * 59
    assert np.array_equal(motors[0].control[:6], np.float32([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]))
    assert np.all(np.isnan(motors[0].control[6:]))
    # offboard_control_mode (direct actuator) every 100 ms of state time: states 0, 25, 50
    assert len(ocm) == 3 and all(m.direct_actuator and not m.position for m in ocm)


def test_commands_go_out_as_vehicle_command_and_the_rate_request_is_answered_locally(node):
    import asyncio
    ep = ZenohEndpoint(node, app_ids=(1, 191))
    sent, got = [], []
    ep._publish = lambda pub, typ, msg, trailing_like_px4=False: sent.append(REG.decode(typ, REG.encode(typ, msg))) or True
    ep.on_message = got.append

    async def go():
        ep.attach(asyncio.get_running_loop())
        ep.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1.0, 6.0, 0.0,
                                                 float("nan"), float("nan"), float("nan"), float("nan")))
        ep.send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 331, 4000, 0, 0, 0, 0, 0))
        await asyncio.sleep(0.01)
    asyncio.run(go())
    assert len(sent) == 1
    c = sent[0]
    assert (c.command, c.param1, c.param2, c.target_system, c.source_system, c.source_component) == (176, 1.0, 6.0, 1, 1, 191)
    assert np.isnan(c.param7) and c.from_external
    assert len(got) == 1 and got[0].command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
    assert got[0].result == mav.MAV_RESULT_UNSUPPORTED


def test_a_vehicle_whose_tokens_name_another_message_version_is_refused(node):
    ep = ZenohEndpoint(node)
    zid, guid = "ff" * 16, "ee" * 16
    good = [entity_token(REG, 0, zid, guid, "actuator_motors", False)]
    assert ep.graph_problems(good) == ([], True)
    bad = [good[0].replace(OBSERVED_HASHES["ActuatorMotors"], "RIHS01_" + "cd" * 32)]
    problems, _ = ep.graph_problems(bad)
    assert len(problems) == 1 and "/fmu/in/actuator_motors" in problems[0] and "RIHS01_cdcd" in problems[0]
    assert ep.graph_problems(ep.node.declare_tokens(publishes=["actuator_motors"])) == ([], False)   # our own


def test_zenoh_urls_name_a_zenoh_endpoint():
    assert parse_zenoh_url("zenoh/tcp/192.0.2.1:7447") == "tcp/192.0.2.1:7447"
    assert parse_zenoh_url("zenoh:tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"
    for bad in ("zenoh/", "zenoh/ftp/x", "tcp/127.0.0.1:7447", ""):
        with pytest.raises(ZenohLinkError, match="zenoh/tcp/HOST:PORT"):
            parse_zenoh_url(bad)


class _FakeAutopilot:
    def __init__(self):
        self.heartbeats = 0

    def offboard_control_mode(self, kind=1):
        self.heartbeats += 1


def test_the_plant_endpoint_answers_like_px4_and_refuses_what_px4_refuses(node):
    from sitl.zenoh_bridge import PlantZenohEndpoint
    ap = _FakeAutopilot()
    ep = PlantZenohEndpoint(node, ap)
    got, out = [], []
    ep.on_message = got.append
    ep._publish = lambda pub, typ, msg, trailing_like_px4=False: out.append((typ, REG.decode(typ, REG.encode_like_px4(typ, msg)))) or True
    m = REG.new("ActuatorMotors")
    cv.fill_motors(m, np.full(6, 0.5), 1, 4242)
    ep._on_sample("actuator_motors", REG.key("actuator_motors"), REG.encode("ActuatorMotors", m), None, 1)
    a = got[-1]
    assert a.get_msgId() == mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET and a.time_usec == 4242
    assert a.controls[:6] == [0.5] * 6 and not a.keeps_offboard_alive
    assert ap.heartbeats == 0
    ocm = REG.new("OffboardControlMode", direct_actuator=True)
    ep._on_sample("offboard_control_mode", REG.key("offboard_control_mode"), REG.encode("OffboardControlMode", ocm), None, 2)
    assert ap.heartbeats == 1
    ocm = REG.new("OffboardControlMode", position=True)
    ep._on_sample("offboard_control_mode", REG.key("offboard_control_mode"), REG.encode("OffboardControlMode", ocm), None, 3)
    assert ap.heartbeats == 1 and ep.counters.rx_invalid == 1
    # longer than PX4's buffer for the message: dropped, like PX4's subscriber does
    ep._on_sample("actuator_motors", REG.key("actuator_motors"), REG.encode("ActuatorMotors", m, trailing=200), None, 4)
    assert ep.counters.rx_bad_packets == 1 and len(got) == 1
    c = REG.new("VehicleCommand", command=400, param1=1.0, target_system=1, target_component=1, source_system=1,
                source_component=191)
    ep._on_sample("vehicle_command", REG.key("vehicle_command"), REG.encode("VehicleCommand", c), None, 5)
    cl = got[-1]
    assert cl.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_LONG and (cl.command, cl.param1) == (400, 1.0)
    assert (cl.get_srcSystem(), cl.get_srcComponent()) == (1, 191)
    # out: heartbeat -> vehicle_status as PX4 sets nav_state / arming_state
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, mav.MAV_MODE_FLAG_SAFETY_ARMED,
                                       px4_custom_mode(PX4_MAIN_AUTO, 3), mav.MAV_STATE_CRITICAL, 3)
    ep.send(hb)
    typ, st = out[-1]
    assert typ == "VehicleStatus" and st.nav_state == cv.NAV_AUTO_LOITER and st.arming_state == 2 and st.failsafe
    ep.send(mav.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191))
    assert out[-1][0] == "VehicleCommandAck" and (out[-1][1].command, out[-1][1].target_component) == (400, 191)
    ep.send(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR))
    assert out[-1][0] == "VehicleLandDetected" and not out[-1][1].landed
