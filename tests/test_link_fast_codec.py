"""The endpoint's own encoder/decoder for the per-period messages (ODOMETRY,
SET_ACTUATOR_CONTROL_TARGET, TIMESYNC) sends pymavlink's very bytes and
reads back pymavlink's very values; a bad CRC is still caught and counted."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.transports import UdpTransport

NAN21 = [float("nan")] + [0.0] * 20


def _pair():
    a = UdpTransport(("127.0.0.1", 0), None)
    b = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", a.local[1]))
    return a, MavlinkEndpoint(b, 1, 1), MavlinkEndpoint(a, 255, 190)


MESSAGES = [
    mav.MAVLink_odometry_message(123456789, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 0.1, -2.5, -1.0,
                                 [0.9, 0.1, -0.2, 0.3], 0.5, 0.0, -0.25, 0.01, 0.0, 3.0, NAN21, NAN21, 0,
                                 mav.MAV_ESTIMATOR_TYPE_MOCAP, 100),
    mav.MAVLink_set_actuator_control_target_message(987654, 0, 1, 1, [0.5, 0.25, 0.0, 1.0, 0.125, 0.75, 0.0, 0.0]),
    mav.MAVLink_timesync_message(0, 1_765_432_100_000_123),
    mav.MAVLink_timesync_message(987_654_321_000, 5),
    mav.MAVLink_timesync_message(0, 0),          # an all-zero payload: MAVLink 2 truncates it to one byte
]


def _same(x, y) -> bool:
    if isinstance(x, list):
        return len(x) == len(y) and all(_same(u, v) for u, v in zip(x, y))
    if isinstance(x, float) and math.isnan(x):
        return isinstance(y, float) and math.isnan(y)
    return x == y


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.get_type())
def test_the_fast_codec_sends_and_reads_what_pymavlink_does(msg):
    rx, ep, peer = _pair()
    ref = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    ref.seq = ep.mav.seq
    want = msg.pack(ref)
    ep.send(msg)
    got = rx.read(1)[0]
    assert bytes(got) == want
    back = peer.feed(got)
    slow = mav.MAVLink(None).parse_buffer(want)
    assert len(back) == 1 and len(slow) == 1
    for name in msg.get_fieldnames():
        assert _same(getattr(back[0], name), getattr(slow[0], name)), name
    assert back[0].get_srcSystem() == 1 and back[0].get_srcComponent() == 1
    # one flipped CRC bit: not accepted, counted
    bad = bytearray(want)
    bad[-1] ^= 0x01
    assert peer.feed(bytes(bad)) == [] and peer.counters.rx_bad_crc == 1


@pytest.mark.parametrize("msg", MESSAGES[:3], ids=lambda m: m.get_type())
def test_an_endpoint_that_reuses_messages_hands_out_one_object_per_type_with_each_datagrams_values(msg):
    """The app's link and the plant's server keep no per-period message past
    its callback: their endpoints decode into one object per type.  Every
    field and the header (sender, sequence) are those of the datagram just
    read, as pymavlink decodes it; a bad CRC is still refused and counted."""
    rx, ep, peer = _pair()
    peer.reuse_messages = True
    other = MavlinkEndpoint(UdpTransport(("127.0.0.1", 0), ("127.0.0.1", rx.local[1])), 7, 42)
    seen = []
    for sender in (ep, other, ep):
        sender.send(msg)
        data = rx.read(1)[0]
        back = peer.feed(data)
        slow = mav.MAVLink(None).parse_buffer(bytes(data))
        assert len(back) == 1 and len(slow) == 1
        for name in msg.get_fieldnames():
            assert _same(getattr(back[0], name), getattr(slow[0], name)), name
        h, hs = back[0]._header, slow[0]._header
        assert (h.srcSystem, h.srcComponent, h.seq, h.mlen) == (hs.srcSystem, hs.srcComponent, hs.seq, hs.mlen)
        assert back[0].get_srcSystem() == sender.sysid and back[0].get_srcComponent() == sender.compid
        seen.append(back[0])
    assert seen[0] is seen[1] is seen[2]
    bad = bytearray(msg.pack(mav.MAVLink(None, srcSystem=1, srcComponent=1)))
    bad[-1] ^= 0x01
    assert peer.feed(bytes(bad)) == [] and peer.counters.rx_bad_crc == 1


def test_an_endpoint_hands_out_a_new_message_per_datagram_unless_told_to_reuse():
    rx, ep, peer = _pair()
    got = []
    for _ in range(2):
        ep.send(MESSAGES[0])
        got += peer.feed(rx.read(1)[0])
    assert len(got) == 2 and got[0] is not got[1]


@pytest.mark.parametrize("order", [1, -1], ids=["long_first", "short_first"])
def test_one_endpoint_packing_messages_of_every_length_in_turn_sends_pymavlinks_bytes_for_each(order):
    """The fast encoder packs every frame into one buffer of the endpoint: a
    short (or truncated) frame after a long one carries none of its bytes."""
    rx, ep, peer = _pair()
    ref = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    for msg in (MESSAGES + MESSAGES[::-1])[::order]:
        ref.seq = ep.mav.seq
        want = msg.pack(ref)
        ep.send(msg)
        assert bytes(rx.read(1)[0]) == want, msg.get_type()


@pytest.mark.parametrize("msg", MESSAGES[:3], ids=lambda m: m.get_type())
def test_a_frame_with_a_truncated_payload_is_read_as_pymavlink_reads_it(msg):
    """A sender may drop any trailing zero bytes of a payload (MAVLink 2):
    the fast decoder pads what is missing, as pymavlink does."""
    import copy
    m = copy.deepcopy(msg)
    for name in ("pose_covariance", "velocity_covariance"):
        if hasattr(m, name):
            setattr(m, name, [0.0] * 21)
    for name in ("frame_id", "child_frame_id", "reset_counter", "estimator_type", "quality",
                 "group_mlx", "target_system", "target_component"):
        if hasattr(m, name):
            setattr(m, name, 0)
    rx, ep, peer = _pair()
    ep.send(m)
    data = rx.read(1)[0]
    assert data[1] < type(m).unpacker.size            # the payload was truncated on the wire
    back = peer.feed(data)
    slow = mav.MAVLink(None).parse_buffer(bytes(data))
    assert len(back) == 1 and len(slow) == 1
    for name in m.get_fieldnames():
        assert _same(getattr(back[0], name), getattr(slow[0], name)), name
