"""Hostile and unlucky packets at the link layer: a forged signing timestamp
cannot lock out the genuine sender, a random datagram never costs the next
frame, the plant keeps its first verified peer whoever else talks to it, and
no other local socket can bind a port that carries commands."""
from __future__ import annotations

import asyncio
import errno
import os
import random
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.config import load_config
from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.transports import UdpTransport, open_transport
from offboard.mission import load_scenario
from sitl.autopilot import Autopilot

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(32))
POISON_TS = 2 ** 48 - 2


def _pair(key=None):
    """Two endpoints on a UDP pair on loopback: (sender, receiver)."""
    rx_t = UdpTransport(("127.0.0.1", 0))
    tx_t = UdpTransport(("127.0.0.1", 0), rx_t.local, learn_remote=False)
    tx = MavlinkEndpoint(tx_t, 1, 1, signing_key=key, link_id=3)
    rx = MavlinkEndpoint(rx_t, 1, mav.MAV_COMP_ID_ONBOARD_COMPUTER, signing_key=key)
    return tx, rx


def _drain(ep, want: int, tries: int = 200) -> list:
    got = []
    for _ in range(tries):
        got += ep.poll()
        if len(got) >= want:
            break
        time.sleep(0.002)
    return got


def _heartbeat():
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_STANDBY, 3)


def _poison(genuine: bytes) -> bytes:
    """A genuine signed frame with its timestamp set to 2^48 - 2: same link
    id, same source, a signature that no longer matches (no key needed)."""
    b = bytearray(genuine)
    b[-12:-6] = struct.pack("<IH", POISON_TS & 0xFFFFFFFF, POISON_TS >> 32)
    return bytes(b)


def test_a_forged_signing_timestamp_does_not_lock_out_later_genuine_frames():
    tx, rx = _pair(KEY)
    try:
        assert tx.send(_heartbeat())
        first = _drain(rx, 1)
        assert [m.get_type() for m in first] == ["HEARTBEAT"]
        poison = _poison(bytes(first[0].get_msgbuf()))
        # what a stock pymavlink receiver makes of the very same bytes: every later
        # genuine frame is "replayed" -- the attack this test guards against
        stock = mav.MAVLink(None)
        stock.signing.secret_key = KEY
        stock.robust_parsing = True
        stock.parse_buffer(bytes(first[0].get_msgbuf()))
        stock.parse_buffer(poison)
        assert stock.signing.stream_timestamps[(3, 1, 1)] == POISON_TS
        # ours: the poison is a bad signature and changes nothing
        tx.send_raw(poison)
        for _ in range(20):
            tx.send(_heartbeat())
        got = _drain(rx, 20)
        assert len(got) == 20 and all(m.get_type() == "HEARTBEAT" for m in got)
        assert rx.counters.rx_bad_signature == 1
        assert max(rx.mav.signing.stream_timestamps.values()) < POISON_TS
        assert rx.mav.signing.timestamp < POISON_TS
        # a replay of a genuine frame is still refused
        tx.send_raw(bytes(got[-1].get_msgbuf()))
        assert _drain(rx, 1, tries=20) == [] and rx.counters.rx_bad_signature == 2
    finally:
        tx.close()
        rx.close()


def test_a_random_datagram_between_frames_loses_no_frame():
    tx, rx = _pair()
    rng = random.Random(7)
    try:
        sent = 0
        for i in range(300):
            # worst case: a datagram that opens a MAVLink 2 frame it never finishes
            junk = bytes([0xFD, rng.randrange(40, 256)]) + os.urandom(rng.randrange(0, 30))
            tx.send_raw(junk if i % 2 else os.urandom(rng.randrange(1, 80)))
            tx.send(mav.MAVLink_odometry_message(1000 + i, 1, 8, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                                 [0.0] * 21, [0.0] * 21, 0, 0, 0))
            sent += 1
        got = [m for m in _drain(rx, sent, tries=500) if m.get_type() == "ODOMETRY"]
        assert [m.time_usec for m in got] == [1000 + i for i in range(sent)]
        assert rx.counters.rx_truncated >= 100
    finally:
        tx.close()
        rx.close()


def test_a_stream_link_still_joins_a_frame_split_across_reads():
    """Serial is a byte stream: a frame in two reads is one frame (no reset)."""
    r, w = os.pipe()
    from offboard.mavlink.transports import FdTransport
    ep = MavlinkEndpoint(FdTransport(r, "pipe"), 1, 191)
    try:
        pkt = _heartbeat().pack(mav.MAVLink(None, 1, 1))
        os.write(w, pkt[:5])
        assert ep.poll() == []
        os.write(w, pkt[5:])
        assert [m.get_type() for m in ep.poll()] == ["HEARTBEAT"]
    finally:
        ep.close()
        os.close(w)


def _plant_with_one_link(signing_key=None):
    ap = Autopilot(load_config(), load_scenario("paper-sim"), lockstep=False, signing_key=signing_key)
    t = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))       # nobody at the configured port
    ap.add_link(t, "onboard")
    return ap, t


def _client(plant_addr, key=None, link_id=0):
    """A pymavlink-style client socket that talks to the plant."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = int((time.time() - 1420070400) * 1e5)

    def send(msg):
        sock.sendto(msg.pack(m), plant_addr)

    def count():
        n = 0
        while True:
            try:
                sock.recvfrom(65535)
                n += 1
            except BlockingIOError:
                return n
    return sock, send, count


def _hb_gcs():
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3)


@pytest.mark.parametrize("signed", [False, True])
def test_the_plant_keeps_its_first_verified_peer_whoever_else_talks(signed):
    key = KEY if signed else None

    async def go():
        ap, t = _plant_with_one_link(key)
        task = asyncio.get_running_loop().create_task(ap.run())
        try:
            # on a signed link an unsigned first datagram is believed in nothing:
            # it neither becomes the peer nor reaches the autopilot
            socks = []
            early, early_send, early_count = _client(t.local)
            if signed:
                early_send(_hb_gcs())
                await asyncio.sleep(0.05)
            good, good_send, good_count = _client(t.local, key)
            good_send(_hb_gcs())
            await asyncio.sleep(0.1)
            bad, bad_send, bad_count = _client(t.local, key)      # same key even: a second sender
            for _ in range(5):
                bad_send(_hb_gcs())
                bad_send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                          1, 0, 0, 0, 0, 0, 0))
            early_count(), good_count(), bad_count()
            await asyncio.sleep(0.3)
            socks += [early, good, bad]
            return ap, t, early_count(), good_count(), bad_count()
        finally:
            task.cancel()
            for s in socks:
                s.close()
    ap, t, n_early, n_good, n_bad = asyncio.run(go())
    c = ap.endpoints[0].counters
    assert n_good > 50                        # ODOMETRY at the control rate keeps coming to the first peer
    assert n_bad == 0 and not ap.armed        # the second sender got nothing, and armed nothing
    assert n_early == 0
    assert c.rx_foreign >= 10
    if signed:
        assert c.rx_unsigned_rejected >= 1


def test_no_other_socket_can_bind_a_port_that_carries_commands():
    for t in (open_transport("udpin://127.0.0.1:0"), UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))):
        try:
            thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            with pytest.raises(OSError) as e:
                thief.bind(t.local)
            assert e.value.errno == errno.EADDRINUSE
            thief.close()
        finally:
            t.close()
