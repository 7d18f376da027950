"""Bad link input at both ends -- garbage bytes, bad CRCs, wrong target ids,
NaN/inf fields, non-unit quaternions, out-of-range rotor commands, duplicated
and reordered packets -- is counted, logged and survived: the lockstep
flight goes on, unchanged."""
from __future__ import annotations

import asyncio
import logging

import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.linked import fly_linked, summarize_linked

from link_faults import FaultyTransport, msgid
from test_link_sim import assert_same_flight

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

EVERY = 37


def _packer(sysid, compid):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return lambda msg: msg.pack(m)


def _decode(pkt):
    return mav.MAVLink(None).parse_buffer(pkt)[0]


def _bad_crc(pkt: bytes) -> bytes:
    b = bytearray(pkt)
    b[12] ^= 0x40
    return bytes(b)


class Injector:
    """Rewrites the datagrams one side receives: every EVERY-th packet of the
    given type comes with one kind of bad company (in turn)."""

    def __init__(self, target_id, kinds):
        self.target_id, self.kinds = target_id, kinds
        self.n = 0
        self.history = []
        self.done = {k.__name__: 0 for k in kinds}

    def __call__(self, datagrams):
        out = []
        for d in datagrams:
            if msgid(d) != self.target_id:
                out.append(d)
                continue
            self.n += 1
            self.history = (self.history + [d])[-4:]
            if self.n % EVERY:
                out.append(d)
                continue
            kind = self.kinds[(self.n // EVERY) % len(self.kinds)]
            out += kind(self, d)
            self.done[kind.__name__] += 1
        return out


# -- what the app receives (plant -> app) -----------------------------------
plant_pack = _packer(1, 1)


def garbage(inj, d):
    return [b"\x00\x13not a mavlink frame\x7f" * 3, d]


def bad_crc(inj, d):
    return [_bad_crc(d), d]


def duplicated(inj, d):
    return [d, d]


def reordered(inj, d):
    return [d, inj.history[0]]           # a state from 3 periods ago arrives late


def _odometry_variant(d, **kw):
    m = _decode(d)
    fields = dict(m.to_dict())
    fields.pop("mavpackettype")
    fields["time_usec"] = m.time_usec + 1
    fields.update(kw)
    return mav.MAVLink_odometry_message(**fields)


def nan_state(inj, d):
    return [d, plant_pack(_odometry_variant(d, x=float("nan"))), plant_pack(_odometry_variant(d, vz=float("inf")))]


def non_unit_quaternion(inj, d):
    return [d, plant_pack(_odometry_variant(d, q=[0.5, 0.0, 0.0, 0.0]))]


def wrong_source(inj, d):
    return [d, _packer(7, 1)(_odometry_variant(d)),
            plant_pack(mav.MAVLink_command_ack_message(mav.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 55))]


# -- what the plant receives (app -> plant) --------------------------------
app_pack = _packer(1, mav.MAV_COMP_ID_ONBOARD_COMPUTER)


def _act(d, **kw):
    m = _decode(d)
    a = dict(time_usec=m.time_usec + 1, group_mlx=0, target_system=1, target_component=1, controls=list(m.controls))
    a.update(kw)
    return app_pack(mav.MAVLink_set_actuator_control_target_message(**a))


def nan_command(inj, d):
    return [d, _act(d, controls=[float("nan")] + [0.5] * 7), _act(d, controls=[float("-inf")] * 8)]


def out_of_range_command(inj, d):
    return [d, _act(d, controls=[1.5] * 6 + [0.0, 0.0])]


def wrong_target(inj, d):
    disarm = mav.MAVLink_command_long_message(9, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0, 0, 0)
    return [d, _act(d, target_system=9), _act(d, target_component=77), app_pack(disarm)]


def _fly_with_injection(transport):
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=7.0"])
    at_app = Injector(mav.MAVLINK_MSG_ID_ODOMETRY,
                      [garbage, bad_crc, duplicated, reordered, nan_state, non_unit_quaternion, wrong_source])
    at_plant = Injector(mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
                        [garbage, bad_crc, duplicated, reordered, nan_command, out_of_range_command, wrong_target])

    async def go():
        return await fly_linked(cfg, sc, transport,
                                wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=at_app),
                                wrap_plant_transport=lambda t: FaultyTransport(t, rx_hook=at_plant))
    res, ap, app = asyncio.run(go())
    return cfg, sc, res, ap, app, at_app, at_plant


def test_bad_input_at_both_ends_is_counted_and_the_flight_goes_on_unchanged(caplog):
    caplog.set_level(logging.WARNING, logger="hexa.link")
    cfg, sc, res, ap, app, at_app, at_plant = _fly_with_injection("udp")
    assert all(v >= 2 for v in at_app.done.values()) and all(v >= 2 for v in at_plant.done.values())
    assert res.status == "completed", res.message
    a = res.counters
    assert a["rx_garbage_bytes"] > 0 and a["rx_bad_crc"] >= 2
    assert a["rx_duplicate"] >= 2 and a["rx_out_of_order"] >= 2
    ia, ip = at_app.done, at_plant.done
    # every refused state counted once, and nothing else: NaN, inf, non-unit quaternion
    assert a["rx_invalid"] == 2 * ia["nan_state"] + ia["non_unit_quaternion"]
    assert a["rx_wrong_target"] >= 2 * 2             # ODOMETRY from system 7, ACK for component 55
    p = ap.endpoints[0].counters.as_dict()
    assert p["rx_garbage_bytes"] > 0 and p["rx_bad_crc"] >= 2
    assert p["rx_duplicate"] >= 2 and p["rx_out_of_order"] >= 2
    assert p["rx_invalid"] == 2 * ip["nan_command"] + ip["out_of_range_command"]     # NaN, -inf, 1.5
    assert p["rx_wrong_target"] >= 3 * 2             # system 9, component 77, a disarm for system 9
    # the stray disarm did nothing, a duplicate never stepped the physics twice: the same flight
    assert_same_flight(run_inproc(cfg, sc).summary,
                       summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0))
    logged = caplog.text
    for kind in ("garbage", "bad CRC", "invalid state", "out of order", "invalid command", "wrong target"):
        assert kind in logged


def test_a_serial_byte_stream_resyncs_after_garbage_and_split_packets():
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=4.0"])
    state = {"n": 0}

    def chop(data: bytes):
        # the plant's bytes reach the app with garbage between packets, packets
        # cut in two, and corrupted telemetry (never a state: that is the next test)
        state["n"] += 1
        if state["n"] % 29 == 0:
            return [b"\x00line noise\x13\x37", data[:7], data[7:]]
        if state["n"] % 31 == 0 and msgid(data) != mav.MAVLINK_MSG_ID_ODOMETRY:
            return [_bad_crc(data)]
        return [data]

    async def go():
        return await fly_linked(cfg, sc, "serial", wrap_plant_transport=lambda t: FaultyTransport(t, tx_hook=chop))
    res, ap, app = asyncio.run(go())
    assert res.status == "completed", res.message
    c = res.counters
    assert c["rx_garbage_bytes"] > 0 and c["rx_bad_crc"] > 0
    assert_same_flight(run_inproc(cfg, sc).summary, summarize_linked(res, app, ap, app.cfg, sc, "serial", False, 1.0))


def test_lost_states_in_lockstep_cost_a_period_each_and_the_flight_goes_on():
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=4.0"])
    seen = {"n": 0, "lost": 0}

    def lose(datagrams):
        out = []
        for d in datagrams:
            if msgid(d) == mav.MAVLINK_MSG_ID_ODOMETRY:
                seen["n"] += 1
                if seen["n"] in (600, 700, 701):      # in flight: one lost, then two in a row
                    seen["lost"] += 1
                    continue
            out.append(d)
        return out

    async def go():
        return await fly_linked(cfg, sc, "udp", wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=lose))
    res, ap, app = asyncio.run(go())
    assert seen["lost"] == 3
    assert res.status == "completed", res.message
    t = res.record.view("t")[:res.n_flight]
    steps = sorted(set((round(x / app.Ts)) for x in (t[1:] - t[:-1])))
    assert steps == [1, 2, 3]            # the controller saw the holes, and went on
