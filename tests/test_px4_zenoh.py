"""PX4 zenoh bridge encodings: type hashes, CDR, keys, tokens, attachment, conversions."""
import struct

import numpy as np

from offboard.control.records import MEASURED, new as new_record
import pytest

from offboard.geometry import quat_to_rot
from offboard.mavlink.codec import odometry_fields
from offboard.px4_zenoh import convert as cv
from offboard.px4_zenoh.messages import (ATTACHMENT, OBSERVED_HASHES, TOPICS, Attachment, DecodeError,
                                         VersionMismatch, check_peer_hash, entity_token, node_token,
                                         parse_entity_token, parse_key, registry, unpack_attachment)

REG = registry()


def test_type_hashes_computed_from_the_definitions_match_the_observed_px4_build():
    for typ, h in OBSERVED_HASHES.items():
        assert REG.hashes[typ] == h, typ
    assert REG.check_observed() == []


def test_a_changed_field_changes_the_type_hash():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    ts = get_typestore(Stores.EMPTY)
    text = REG.texts["OffboardControlMode"].replace("bool direct_actuator", "bool direct_actuators")
    ts.register(get_types_from_msg(text, "px4_msgs/msg/OffboardControlMode"))
    assert ts.hash_rihs01("px4_msgs/msg/OffboardControlMode") != OBSERVED_HASHES["OffboardControlMode"]


def _random_message(typ, rng):
    fields = {}
    for name, desc in REG.store.fielddefs[f"px4_msgs/msg/{typ}"][1]:
        if desc[0] == 1:
            t = desc[1][0]
            if t == "bool":
                v = bool(rng.integers(2))
            elif t.startswith("float"):
                v = float(np.float32(rng.normal())) if t == "float32" else float(rng.normal())
            else:
                bits = int(t.lstrip("uint")) if t.startswith(("uint", "int")) else 8
                lo, hi = (0, 2 ** bits - 1) if t.startswith("u") else (-2 ** (bits - 1), 2 ** (bits - 1) - 1)
                v = int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if bits < 64 else np.uint64))
            fields[name] = v
        else:
            n = desc[1][1]
            fields[name] = rng.normal(size=n).astype(np.float32)
    return REG.new(typ, **fields), fields


@pytest.mark.parametrize("typ", sorted({t.type for t in TOPICS.values()}))
def test_every_message_round_trips_field_by_field_with_px4_trailing_bytes(typ):
    rng = np.random.default_rng(len(typ))
    msg, fields = _random_message(typ, rng)
    wire = REG.encode_like_px4(typ, msg)
    assert wire[:4] == b"\x00\x01\x00\x00"
    assert len(wire) == 4 + REG.struct_size[typ] + 24 > len(REG.encode(typ, msg))
    back = REG.decode(typ, wire)
    for name, v in fields.items():
        got = getattr(back, name)
        if isinstance(v, np.ndarray):
            assert np.array_equal(got, v), name
        else:
            assert got == v, name


def test_vehicle_attitude_goes_out_in_the_84_bytes_px4_sends():
    assert len(REG.encode_like_px4("VehicleAttitude", REG.new("VehicleAttitude"))) == 84


def _xcdr1(fmt_fields, data):
    """A second decoder: plain struct with XCDR1 alignment (natural, from after the header)."""
    assert data[:4] == b"\x00\x01\x00\x00"
    pos, out = 0, []
    body = data[4:]
    for code, n in fmt_fields:
        size = struct.calcsize("<" + code)
        pos = (pos + size - 1) // size * size
        vals = struct.unpack_from(f"<{n}{code}", body, pos)
        out.append(vals if n > 1 else vals[0])
        pos += size * n
    return out


def test_a_plain_struct_decoder_reads_what_we_write_for_odometry():
    x = np.r_[1.5, -2.0, -3.25, np.cos(0.2), 0.0, 0.0, np.sin(0.2), 0.4, -0.3, 0.2, 0.01, -0.02, 0.03]
    m = REG.new("VehicleOdometry")
    cv.fill_odometry(m, x, 123456789, np.empty(13))
    wire = REG.encode_like_px4("VehicleOdometry", m)
    ts, tss, pf, pos, q, vf, vel, om, pv, ov, vv, rc, qual = _xcdr1(
        [("Q", 1), ("Q", 1), ("B", 1), ("f", 3), ("f", 4), ("B", 1), ("f", 3), ("f", 3), ("f", 3), ("f", 3),
         ("f", 3), ("B", 1), ("b", 1)], wire)
    f = odometry_fields(x)
    assert ts == tss == 123456789 and pf == 1 and vf == 3
    assert np.array_equal(np.float32(pos), f.pos) and np.array_equal(np.float32(q), f.q)
    assert np.array_equal(np.float32(vel), f.vel_body) and np.array_equal(np.float32(om), f.omega)


def test_a_plain_struct_decoder_reads_our_motors_and_commands():
    m = REG.new("ActuatorMotors")
    cmd = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    cv.fill_motors(m, cmd, 77, 55)
    ts, tss, rev, ctl = _xcdr1([("Q", 1), ("Q", 1), ("H", 1), ("f", 12)], REG.encode("ActuatorMotors", m))
    assert (ts, tss, rev) == (77, 55, 0)
    assert np.array_equal(np.float32(ctl[:6]), np.float32(cmd)) and np.all(np.isnan(ctl[6:]))
    c = REG.new("VehicleCommand", command=176, param1=1.0, param2=6.0, param5=12.5, target_system=1,
                target_component=1, source_system=1, source_component=191, from_external=True)
    vals = _xcdr1([("Q", 1), ("f", 4), ("d", 2), ("f", 1), ("I", 1), ("B", 1), ("B", 1), ("B", 1), ("H", 1),
                   ("B", 1), ("?", 1)], REG.encode("VehicleCommand", c))
    assert vals[1][:2] == (1.0, 6.0) and vals[2][0] == 12.5 and vals[4] == 176 and vals[8] == 191 and vals[10]


def test_garbage_payloads_are_refused_with_one_line():
    good = REG.encode("VehicleOdometry", REG.new("VehicleOdometry"))
    for bad, why in ((b"", "shorter"), (b"\x00\x01", "shorter"), (good[:40], "does not hold"),
                     (b"\x00\x03\x00\x00" + good[4:], "encapsulation"), (b"\x00\x07" + good[2:], "encapsulation")):
        with pytest.raises(DecodeError, match=why) as e:
            REG.decode("VehicleOdometry", bad)
        assert "\n" not in str(e.value)


def test_keys_follow_px4s_construction():
    assert REG.key("vehicle_odometry") == ("0/fmu/out/vehicle_odometry/px4_msgs::msg::dds_::VehicleOdometry_/"
                                           + OBSERVED_HASHES["VehicleOdometry"])
    assert REG.key("actuator_motors", domain=7).startswith("7/fmu/in/actuator_motors/px4_msgs::msg::dds_::ActuatorMotors_/RIHS01_78573ab1")
    k = parse_key(REG.key("vehicle_command"))
    assert (k.domain, k.direction, k.topic, k.type) == (0, "in", "vehicle_command", "VehicleCommand")
    for bad in ("0/fmu/out/vehicle_odometry", "x/fmu/out/a/px4_msgs::msg::dds_::A_/h", "0/fmu/sideways/a/b/c"):
        with pytest.raises(DecodeError):
            parse_key(bad)


def test_liveliness_tokens_have_the_rmw_zenoh_form_px4_uses():
    zid, guid = "0123456789abcdef0123456789abcdef", "aabbcc" + "0" * 26
    assert node_token(0, zid, guid) == f"@ros2_lv/0/{zid}/0/0/NN/%/%/px4_{guid}"
    tok = entity_token(REG, 0, zid, guid, "vehicle_odometry", publisher=True)
    assert tok == (f"@ros2_lv/0/{zid}/0/11/MP/%/%/px4_{guid}/%fmu%out%vehicle_odometry/"
                   f"px4_msgs::msg::dds_::VehicleOdometry_/{OBSERVED_HASHES['VehicleOdometry']}/::,7:,:,:,,")
    e = parse_entity_token(entity_token(REG, 0, zid, guid, "actuator_motors", publisher=False))
    assert (e.kind, e.topic_path, e.type, e.type_hash) == ("MS", "fmu/in/actuator_motors", "ActuatorMotors",
                                                           OBSERVED_HASHES["ActuatorMotors"])
    assert parse_entity_token(node_token(0, zid, guid)) is None


def test_another_px4_message_version_is_refused_naming_topic_and_hashes():
    check_peer_hash(REG, "vehicle_status", OBSERVED_HASHES["VehicleStatus"])
    with pytest.raises(VersionMismatch, match=r"/fmu/out/vehicle_status: the vehicle uses VehicleStatus RIHS01_dead.*8765275b"):
        check_peer_hash(REG, "vehicle_status", "RIHS01_dead")


def test_the_attachment_is_the_33_bytes_of_rmw_zenoh():
    a = Attachment(42, 1_700_000_000_123_456_789, bytes(range(16)))
    raw = a.pack()
    assert len(raw) == ATTACHMENT.size == 33 and raw[16] == 16
    assert unpack_attachment(raw) == a
    for bad in (None, raw[:32], raw[:16] + b"\x08" + raw[17:]):
        with pytest.raises(DecodeError):
            unpack_attachment(bad)


def _odometry(pos, q, vel, om, vframe=cv.VELOCITY_FRAME_NED, pframe=cv.POSE_FRAME_NED):
    return REG.new("VehicleOdometry", pose_frame=pframe, velocity_frame=vframe,
                   position=np.float32(pos), q=np.float32(q), velocity=np.float32(vel),
                   angular_velocity=np.float32(om))


def test_odometry_becomes_the_13_float_state_in_ned_with_body_rates():
    q = np.array([np.cos(0.4), 0.1, -0.2, np.sin(0.4)])
    q /= np.linalg.norm(q)
    q32 = np.float32(q)
    v_ned = np.array([1.0, -2.0, 0.5])
    out = new_record(MEASURED)
    assert cv.state_from_odometry(_odometry([1, 2, -3], q, v_ned, [0.1, 0.2, 0.3]), out) == cv.OK
    assert np.array_equal(out["position"], np.float32([1, 2, -3])) and np.array_equal(out["q"], q32)
    assert np.array_equal(out["velocity"], np.float32(v_ned))
    assert np.array_equal(out["angular_velocity"], np.float32([0.1, 0.2, 0.3]))
    # the same velocity given in body FRD comes back in NED
    v_body = quat_to_rot(q32.astype(float)).T @ v_ned
    out2 = new_record(MEASURED)
    assert cv.state_from_odometry(_odometry([1, 2, -3], q, v_body, [0.1, 0.2, 0.3], cv.VELOCITY_FRAME_BODY_FRD), out2) == cv.OK
    assert np.allclose(out2["velocity"], v_ned, atol=1e-6)


def test_nan_non_unit_quaternion_and_foreign_frames_are_refused_and_leave_the_state():
    out = np.full((), 7.0, MEASURED)
    q = [1.0, 0.0, 0.0, 0.0]
    assert cv.state_from_odometry(_odometry([np.nan, 0, 0], q, [0, 0, 0], [0, 0, 0]), out) == cv.NOT_FINITE
    assert cv.state_from_odometry(_odometry([0, 0, 0], [np.nan, 0, 0, 0], [0, 0, 0], [0, 0, 0]), out) == cv.NOT_FINITE
    assert cv.state_from_odometry(_odometry([0, 0, 0], [0.9, 0, 0, 0], [0, 0, 0], [0, 0, 0]), out) == cv.BAD_QUATERNION
    assert cv.state_from_odometry(_odometry([0, 0, 0], q, [0, 0, 0], [0, 0, 0], pframe=2), out) == cv.BAD_FRAME
    assert cv.state_from_odometry(_odometry([0, 0, 0], q, [0, 0, 0], [0, 0, 0], vframe=2), out) == cv.BAD_FRAME
    assert all(np.all(out[name] == 7.0) for name in MEASURED.names)


def test_the_plant_odometry_decodes_to_what_the_mavlink_path_gives():
    from offboard.mavlink.codec import decode_odometry, encode_odometry
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        x = np.r_[rng.normal(size=3), q / np.linalg.norm(q), rng.normal(size=6)]
        m = REG.new("VehicleOdometry")
        cv.fill_odometry(m, x, 1, np.empty(13))
        m = REG.decode("VehicleOdometry", REG.encode_like_px4("VehicleOdometry", m))
        got = new_record(MEASURED)
        assert cv.state_from_odometry(m, got) == cv.OK
        f = np.empty(13)
        encode_odometry(x, f)
        want = new_record(MEASURED)
        decode_odometry(f, want[()])
        assert got == want


def test_motors_carry_rotors_1_to_6_and_nan_elsewhere():
    m = REG.new("ActuatorMotors")
    cv.fill_motors(m, np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0]), 10, 5)
    assert cv.motors_valid(m) and np.all(np.isnan(m.control[6:]))
    m.control[2] = 1.2
    assert not cv.motors_valid(m)
    m.control[2] = np.nan
    assert not cv.motors_valid(m)


def test_nav_state_follows_px4s_mode_mapping():
    from offboard.mavlink.codec import PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_RTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD
    assert cv.nav_state_of(PX4_MAIN_OFFBOARD, 0) == 14
    assert cv.nav_state_of(PX4_MAIN_AUTO, PX4_AUTO_LOITER) == 4
    assert cv.nav_state_of(PX4_MAIN_AUTO, PX4_AUTO_RTL) == 5
    assert cv.nav_state_of(PX4_MAIN_AUTO, PX4_AUTO_LAND) == 18
    for nav in (0, 1, 2, 4, 5, 14, 18):
        assert cv.nav_state_of(*cv.mode_of_nav_state(nav)) == nav


def test_the_shipped_px4_releases_differ_only_in_vehicle_status():
    from offboard.px4_zenoh.messages import RELEASES, release_speaking
    hashes = {name: registry(name).hashes for name in RELEASES}
    # computed from px4_msgs release/1.17 and release/1.18 (PX4 a64536802b5a, 993f542f4d97)
    assert hashes["v1.17"]["VehicleStatus"] == "RIHS01_828bddbb7d4c2aa6ad93757955f6893be1ec5d8f11885ec7715bcdd76b5226c9"
    assert hashes["v1.18"]["VehicleStatus"] == "RIHS01_573d6f1a6c3fafbced3ec730dc37f16e96ff0596b64cc651515b31b4b3507c6f"
    for name, h in hashes.items():
        assert {t: v for t, v in h.items() if t != "VehicleStatus"} == \
            {t: v for t, v in REG.hashes.items() if t != "VehicleStatus"}, name
        assert release_speaking("VehicleStatus", h["VehicleStatus"]).release == name
    assert release_speaking("VehicleStatus", "RIHS01_00") is None
