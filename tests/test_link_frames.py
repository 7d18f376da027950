"""The compiled per-period frames (offboard.mavlink.frames) against pymavlink,
the reference: the packers write pymavlink's very bytes (trailing zeros
dropped, CRC), the decoders read pymavlink's very values and make the
link's checks in the same pass; an endpoint that signs still sends them
signed, and the handlers on both ends count what they refuse."""
from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.control.records import MEASURED, new as new_record
from offboard.mavlink import frames
from offboard.mavlink.codec import state_from_odometry
from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.transports import Transport

NAN42 = np.full(42, np.nan)


def _odometry_case(rng, k):
    f = rng.standard_normal(13).astype(np.float32).astype(float)
    f[3:7] /= np.linalg.norm(f[3:7])
    if k % 4 == 0:
        f[10:13] = 0.0                     # zero rates: still inside the payload
    cov = NAN42 if k % 2 else rng.standard_normal(42)
    quality = 0 if k % 3 == 0 else 100     # 0: the payload's trailing zero is dropped
    est = 0 if k % 3 == 0 else mav.MAV_ESTIMATOR_TYPE_MOCAP
    child = mav.MAV_FRAME_LOCAL_NED if k % 5 == 0 else mav.MAV_FRAME_BODY_FRD
    tu = int(rng.integers(0, 2 ** 63))
    msg = mav.MAVLink_odometry_message(tu, mav.MAV_FRAME_LOCAL_NED, child, *f[0:3], list(f[3:7]), *f[7:13],
                                       list(cov[:21]), list(cov[21:]), k & 0xFF, est, quality)
    return f, cov, child, tu, k & 0xFF, est, quality, msg


def _packed(msg, seq, sysid, compid) -> bytes:
    ref = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    ref.seq = seq
    return bytes(msg.pack(ref))


def test_the_compiled_odometry_frame_is_pymavlinks_bytes_and_reads_back_as_the_message_path_reads_it():
    rng = np.random.default_rng(7)
    buf, work = frames.frame_buffer(), frames.scratch()
    for k in range(60):
        f, cov, child, tu, reset, est, quality, msg = _odometry_case(rng, k)
        n = frames.pack_odometry(buf, work, k, 1, 1, tu, f, cov, mav.MAV_FRAME_LOCAL_NED, child, reset, est, quality)
        want = _packed(msg, k, 1, 1)
        assert bytes(buf[:n]) == want, k
        # decoded: the very record pymavlink's message gives through the codec
        fast, slow = new_record(MEASURED), new_record(MEASURED)
        status, t = frames.odometry_state(want, fast, work)
        state_from_odometry(mav.MAVLink(None).parse_buffer(want)[0], slow)      # pymavlink decodes, the codec converts
        assert status == frames.OK and t == tu
        assert fast.tobytes() == slow.tobytes(), k


def test_the_compiled_actuator_frame_is_pymavlinks_bytes_and_reads_back_its_six_controls():
    rng = np.random.default_rng(8)
    buf, work = frames.frame_buffer(), frames.scratch()
    out = np.zeros(6)
    for k in range(60):
        ctl = rng.uniform(0.0, 1.0, 6)
        if k % 3 == 0:
            ctl[3:] = 0.0                  # trailing zero controls: dropped with the targets' zeros
        tu = int(rng.integers(0, 2 ** 63))
        ts, tc = (k % 2, k % 3)
        msg = mav.MAVLink_set_actuator_control_target_message(tu, 0, ts, tc, list(ctl) + [0.0, 0.0])
        n = frames.pack_actuator(buf, work, k, 1, 191, tu, ctl, 0, ts, tc)
        want = _packed(msg, k, 1, 191)
        assert bytes(buf[:n]) == want, k
        status, t, group, ts2, tc2 = frames.actuator_controls(want, out, work)
        slow = mav.MAVLink(None).parse_buffer(want)[0]
        assert (status, t, group, ts2, tc2) == (frames.OK, tu, 0, ts, tc)
        assert out.tolist() == slow.controls[:6]


@pytest.mark.parametrize("bad, want", [((6, float("nan")), frames.NOT_FINITE), ((0, float("inf")), frames.NOT_FINITE),
                                       ((3, 2.0), frames.BAD_QUATERNION), ((4, 0.6), frames.BAD_QUATERNION)])
def test_an_odometry_frame_with_nan_inf_or_a_non_unit_quaternion_is_refused_and_leaves_the_state_alone(bad, want):
    f = np.array([1.0, 2.0, -3.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.5])
    f[bad[0]] = bad[1]
    buf, work = frames.frame_buffer(), frames.scratch()
    n = frames.pack_odometry(buf, work, 0, 1, 1, 5, f, NAN42, 1, 12, 0, 0, 100)
    x = new_record(MEASURED)
    x["position"] = 7.0
    before = x.tobytes()
    assert frames.odometry_state(bytes(buf[:n]), x, work)[0] == want
    assert x.tobytes() == before


@pytest.mark.parametrize("i, v, want", [(0, -0.01, frames.OUT_OF_RANGE), (5, 1.01, frames.OUT_OF_RANGE),
                                        (2, float("nan"), frames.NOT_FINITE), (4, float("-inf"), frames.NOT_FINITE)])
def test_an_actuator_frame_with_a_control_outside_0_1_or_not_finite_is_refused(i, v, want):
    ctl = np.full(6, 0.5)
    ctl[i] = v
    buf, work = frames.frame_buffer(), frames.scratch()
    n = frames.pack_actuator(buf, work, 0, 1, 191, 5, ctl, 0, 1, 1)
    assert frames.actuator_controls(bytes(buf[:n]), np.zeros(6), work)[0] == want


class _Wire(Transport):
    datagrams = True
    name = "wire"

    def __init__(self):
        self.sent = []

    def fileno(self):
        return -1

    def write(self, data):
        self.sent.append(bytes(data))
        return True


def test_a_signing_endpoint_sends_the_compiled_frame_signed_and_its_peer_verifies_it():
    key = bytes(range(32))
    w = _Wire()
    ep = MavlinkEndpoint(w, 1, 1, signing_key=key)
    f = np.array([1.0, 2.0, -3.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.5])
    assert ep.send_frame(frames.pack_odometry, 42, f, NAN42, 1, 12, 0, 0, 100)
    data = w.sent[-1]
    assert data[2] & mav.MAVLINK_IFLAG_SIGNED and len(data) == data[1] + 12 + 13
    peer = MavlinkEndpoint(_Wire(), 1, 191, signing_key=key)
    got = peer.feed(data)
    assert len(got) == 1 and got[0].time_usec == 42 and got[0].z == -3.0
    stranger = MavlinkEndpoint(_Wire(), 1, 191, signing_key=bytes(32))
    assert stranger.feed(data) == [] and stranger.counters.rx_bad_signature == 1


def test_a_frame_handler_gets_only_whole_frames_with_a_good_crc_and_a_bad_one_is_counted():
    w = _Wire()
    src = MavlinkEndpoint(w, 1, 1)
    f = np.array([1.0, 2.0, -3.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.5])
    src.send_frame(frames.pack_odometry, 42, f, NAN42, 1, 12, 0, 0, 100)
    good = w.sent[-1]

    class _Rx(_Wire):
        def __init__(self, items):
            super().__init__()
            self.items = items

        def read(self, limit=None):
            out, self.items = self.items, []
            return out

    bad = bytearray(good)
    bad[20] ^= 0x40
    rx = _Rx([good, bytes(bad), good + good])
    ep = MavlinkEndpoint(rx, 1, 191)
    taken, messages = [], []
    ep.take_frames(mav.MAVLINK_MSG_ID_ODOMETRY, taken.append)
    ep.on_message = messages.append
    ep.serve()
    assert taken == [good]                      # the whole good frame, once
    assert ep.counters.rx_bad_crc == 1          # the flipped bit: pymavlink's path counted it
    assert len(messages) == 2                   # two frames in one datagram: message objects
    assert ep.counters.rx_packets == 3 and ep.counters.by_type["ODOMETRY"] == 3
