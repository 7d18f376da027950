"""Both ends of the zenoh bridge translate exactly, and bad input is counted, not believed."""
from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.mavlink.codec import PX4_AUTO_LAND, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, px4_custom_mode
from offboard.px4_zenoh import convert as cv
from offboard.app.link import CMD_ARM, CMD_LAND, CMD_OFFBOARD, CMD_STATE_RATE, LANDED_IN_AIR, LANDED_ON_GROUND, \
    RESULT_UNSUPPORTED
from offboard.px4_zenoh.link import ZenohAutopilotLink, parse_zenoh_url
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


def _link(node, **kw):
    link = ZenohAutopilotLink(node, **kw)
    got = {"states": [], "acks": [], "status": 0, "events": []}
    link.on_state = lambda tu, x, t_in: got["states"].append((tu, x.copy()))
    link.on_ack = lambda cmd, res: got["acks"].append((cmd, res))
    link.on_status = lambda: got.__setitem__("status", got["status"] + 1)
    link.on_event = got["events"].append
    return link, got


def test_the_app_link_turns_px4_topics_into_what_the_session_reads(node):
    link, got = _link(node)
    st = REG.new("VehicleStatus", nav_state=cv.NAV_OFFBOARD, arming_state=cv.ARMING_STATE_ARMED, system_id=1,
                 component_id=1)
    link._on_sample("vehicle_status", REG.key("vehicle_status"), REG.encode_like_px4("VehicleStatus", st), None, 1)
    assert link.found and link.armed and link.in_offboard and link.mode_name == "OFFBOARD" and got["status"] == 1
    assert "found" in got["events"][0]
    q = np.float32([np.cos(0.1), 0, 0, np.sin(0.1)])
    od = REG.new("VehicleOdometry", timestamp=99, timestamp_sample=42, pose_frame=1, velocity_frame=1,
                 position=np.float32([1, 2, 3]), q=q, velocity=np.float32([4, 5, 6]),
                 angular_velocity=np.float32([7, 8, 9]))
    link._on_sample("vehicle_odometry", REG.key("vehicle_odometry"), REG.encode_like_px4("VehicleOdometry", od), None, 2)
    tu, x = got["states"][-1]
    assert tu == 42                                                     # timestamp_sample, not timestamp
    f32 = lambda v: np.float32(v).astype(float)                         # noqa: E731
    assert np.array_equal(x["position"], f32([1, 2, 3])) and np.array_equal(x["q"], q.astype(float))
    assert np.array_equal(x["velocity"], f32([4, 5, 6])) and np.array_equal(x["angular_velocity"], f32([7, 8, 9]))
    st.nav_state = cv.nav_state_of(PX4_MAIN_AUTO, PX4_AUTO_LAND)
    st.arming_state = cv.ARMING_STATE_DISARMED
    link._on_sample("vehicle_status", REG.key("vehicle_status"), REG.encode("VehicleStatus", st), None, 4)
    assert not link.armed and not link.in_offboard and link.mode_name == "AUTO_LAND"
    ld = REG.new("VehicleLandDetected", landed=False)
    link._on_sample("vehicle_land_detected", REG.key("vehicle_land_detected"), REG.encode("VehicleLandDetected", ld), None, 5)
    assert link.landed is LANDED_IN_AIR
    ld.landed = True
    link._on_sample("vehicle_land_detected", REG.key("vehicle_land_detected"), REG.encode("VehicleLandDetected", ld), None, 6)
    assert link.landed is LANDED_ON_GROUND
    assert link.counters.rx_packets == 5 and link.counters.bad_total() == 0


def test_garbage_bad_states_foreign_frames_and_other_versions_never_reach_the_session(node):
    link, got = _link(node)
    q1 = np.float32([1, 0, 0, 0])
    good = REG.encode("VehicleOdometry", REG.new("VehicleOdometry", pose_frame=1, velocity_frame=1, q=q1))
    k = REG.key("vehicle_odometry")
    for bad in (b"", good[:30], b"\x00\x03\x00\x00" + good[4:]):
        link._on_sample("vehicle_odometry", k, bad, None, 1)
    assert link.counters.rx_bad_packets == 3
    for fields in ({"pose_frame": 2, "velocity_frame": 1, "q": q1},
                   {"pose_frame": 1, "velocity_frame": 1, "q": np.float32([0.9, 0, 0, 0])},
                   {"pose_frame": 1, "velocity_frame": 1, "q": q1, "position": np.float32([0, np.nan, 0])}):
        link._on_sample("vehicle_odometry", k, REG.encode("VehicleOdometry", REG.new("VehicleOdometry", **fields)), None, 1)
    assert link.counters.rx_invalid == 3
    link._on_sample("vehicle_odometry", _other_hash_key("vehicle_odometry"), good, None, 1)
    assert link.counters.rx_version_mismatch == 1
    assert "vehicle_odometry" in link.version_mismatch and "RIHS01_abab" in link.version_mismatch
    assert OBSERVED_HASHES["VehicleOdometry"] in link.version_mismatch
    ack = REG.new("VehicleCommandAck", command=400, result=0, target_system=1, target_component=42)
    link._pending[400] = "arm"
    link._on_sample("vehicle_command_ack", REG.key("vehicle_command_ack"), REG.encode("VehicleCommandAck", ack), None, 1)
    assert link.counters.rx_wrong_target == 1 and got["acks"] == []
    assert got["states"] == []
    link._on_sample("vehicle_odometry", k, good, None, 1)
    assert len(got["states"]) == 1


def test_a_vehicle_status_of_another_known_px4_release_is_read_with_that_releases_definition(node):
    link, got = _link(node)
    v18 = registry("v1.18")
    st = v18.new("VehicleStatus", nav_state=cv.NAV_OFFBOARD, arming_state=cv.ARMING_STATE_ARMED, system_id=1,
                 component_id=1, accepts_offboard_setpoints=True)
    link._on_sample("vehicle_status", v18.key("vehicle_status"), v18.encode_like_px4("VehicleStatus", st), None, 1)
    assert link.found and link.armed and link.in_offboard and link.peer_releases["vehicle_status"] == "v1.18"
    assert link.counters.rx_version_mismatch == 0 and link.version_mismatch == ""
    # the same bytes under our own hash would be misread: the hash decides, not the length
    assert REG.hashes["VehicleStatus"] != v18.hashes["VehicleStatus"]


def _capture(link):
    sent = []
    link._publish = lambda pub, typ, msg, trailing_like_px4=False: sent.append((typ, REG.decode(typ, REG.encode(typ, msg)))) or True
    return sent


def test_rotor_commands_go_out_as_actuator_motors_with_the_state_time_and_nan_beyond_six(node):
    link, _ = _link(node, offboard_mode_rate_hz=10.0)
    sent = _capture(link)
    cmd = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    for k in range(60):                                   # 60 states at 250 Hz = 0.24 s
        link.send_rotors(1_000_000 + 4000 * k, cmd)
    motors = [m for t, m in sent if t == "ActuatorMotors"]
    ocm = [m for t, m in sent if t == "OffboardControlMode"]
    assert len(motors) == 60 and motors[-1].timestamp_sample == 1_000_000 + 4000 * 59
    assert np.array_equal(motors[0].control[:6], np.float32(cmd)) and np.all(np.isnan(motors[0].control[6:]))
    # offboard_control_mode (direct actuator) every 100 ms of state time: states 0, 25, 50
    assert len(ocm) == 3 and all(m.direct_actuator and not m.position for m in ocm)
    assert [t for t, _ in sent[:2]] == ["OffboardControlMode", "ActuatorMotors"]
    # primed before OFFBOARD (no state to answer): offboard_control_mode goes with every command
    sent.clear()
    for _ in range(5):
        link.send_rotors(0, cmd)
    assert [t for t, _ in sent] == ["OffboardControlMode", "ActuatorMotors"] * 5


def test_vehicle_commands_follow_px4s_numbering_and_acks_reach_the_waiting_command(node):
    import asyncio
    link, got = _link(node, app_ids=(1, 191))
    sent = _capture(link)

    async def go():
        link.attach(asyncio.get_running_loop())
        rate = await link.command(CMD_STATE_RATE, 250.0, retries=1, timeout=0.5)
        fut = asyncio.ensure_future(link.command(CMD_OFFBOARD, retries=1, timeout=2.0))
        await asyncio.sleep(0.01)
        ack = REG.new("VehicleCommandAck", command=176, result=0, target_system=1, target_component=191)
        link._on_sample("vehicle_command_ack", REG.key("vehicle_command_ack"), REG.encode("VehicleCommandAck", ack), None, 1)
        return rate, await fut
    rate, offboard = asyncio.run(go())
    assert rate == RESULT_UNSUPPORTED and offboard == 0
    assert len(sent) == 1
    c = sent[0][1]
    assert (c.command, c.param1, c.param2, c.param3, c.source_system, c.source_component) == (176, 1.0, 6.0, 0.0, 1, 191)
    assert np.isnan(c.param7) and c.from_external and c.target_system == 1
    link._send_command(CMD_LAND, 0, ())
    link._send_command(CMD_ARM, 1, ())
    assert (sent[1][1].command, sent[1][1].param2, sent[1][1].param3) == (176, 4.0, 6.0)
    assert (sent[2][1].command, sent[2][1].param1, sent[2][1].confirmation) == (400, 1.0, 1)


def test_a_vehicle_whose_tokens_name_another_message_version_is_refused(node):
    ep = ZenohAutopilotLink(node)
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


@pytest.mark.parametrize("argv, code, words", [
    (["fly", "--connect", "zenoh/ftp/x", "--scenario", "paper-sim", "--yes"], 2, "zenoh/tcp/HOST:PORT"),
    (["fly", "--connect", "zenoh/tcp/127.0.0.1:1", "--scenario", "paper-sim", "--yes"], 2, "cannot open a zenoh session"),
    (["sim", "--transport", "zenoh", "--set", "px4_zenoh.px4_release=v9"], 2, "must be one of"),
    (["status", "--connect", "zenoh/tcp/127.0.0.1:1", "--timeout", "1"], 1, "cannot open a zenoh session"),
])
def test_bad_zenoh_input_on_the_command_line_gets_one_line(argv, code, words):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "offboard.cli", *argv], capture_output=True, text=True, timeout=120)
    assert r.returncode == code, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr
