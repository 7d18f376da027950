"""The reliability campaign (kept short, lockstep where the fault allows):
loss 5 % and 20 %, delay and jitter, reordering, a one-datagram hijack,
a signing poison, garbage at both ends and on the GCS port, port stealing.
Each case states its outcome -- the flight tracks, or ends in a stated safe
way with the right verdict -- and the flight log is whole (closed, every
row the app recorded, link statistics in it)."""
from __future__ import annotations

import asyncio
import errno
import os
import random
import socket
import struct

import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.flightlog.reader import read_flight
from offboard.flightlog.recorder import ULogSink
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.linked import fly_linked, summarize_linked

from link_faults import FaultyTransport, msgid
from test_link_sim import assert_same_flight

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

KEY = bytes(range(32))
ODOM, ACT = mav.MAVLINK_MSG_ID_ODOMETRY, mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET


def _fly(tmp_path, duration=7.5, realtime=False, **kw):
    cfg = load_config()
    sc = load_scenario("paper-sim", [f"scenario.duration_s={duration}"])
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, transport="udp", lockstep=not realtime)
    kw.setdefault("plant_kwargs", {"lockstep_grace_s": 0.02})     # a lost packet costs 20 ms of wall, not 250
    sinks = [sink] + list(kw.pop("sinks", []))
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", realtime, sinks=sinks, **kw))
    sink.close()
    fl = read_flight(tmp_path / "f.ulg")
    assert fl.closed and fl.n == app.rec.n                    # the log is whole
    assert fl.link["received"][-1] > 0
    return cfg, sc, res, ap, app, fl


def _regulate_rms(res, app, ap, cfg, sc):
    s = summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0)
    return next(p for p in s["phases"] if p["name"] == "regulate")["force_rms_error_N"], s


class Loss:
    """Drops each packet of the given types with probability p (seeded)."""

    def __init__(self, p, ids, seed):
        self.p, self.ids, self.rng, self.n = p, ids, random.Random(seed), 0

    def __call__(self, datagrams):
        out = []
        for d in datagrams:
            if msgid(d) in self.ids and self.rng.random() < self.p:
                self.n += 1
                continue
            out.append(d)
        return out


def test_5_percent_loss_both_ways_still_tracks_the_force(tmp_path):
    to_app, to_plant = Loss(0.05, {ODOM}, 1), Loss(0.05, {ACT}, 2)
    cfg, sc, res, ap, app, fl = _fly(tmp_path, duration=10.0,
                                     wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=to_app),
                                     wrap_plant_transport=lambda t: FaultyTransport(t, rx_hook=to_plant))
    assert res.status == "completed", res.message
    assert to_app.n > 70 and to_plant.n > 70
    rms, _ = _regulate_rms(res, app, ap, cfg, sc)
    assert rms <= 0.1                                            # N, at 10 N (t = 7..10 s)
    assert 50 < fl.link["lost"][-1] <= to_app.n                  # the in-flight share of the drops, logged


def test_20_percent_loss_ends_completed_or_in_the_autopilots_failsafe_on_the_ground(tmp_path):
    to_app, to_plant = Loss(0.2, {ODOM}, 3), Loss(0.2, {ACT, mav.MAVLINK_MSG_ID_COMMAND_LONG}, 4)
    cfg, sc, res, ap, app, fl = _fly(tmp_path, duration=4.0, plant_settle_s=30.0,
                                     wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=to_app),
                                     wrap_plant_transport=lambda t: FaultyTransport(t, rx_hook=to_plant))
    # the take-over survives the loss (commands retried every 0.15 s, the stream kept up)
    assert any("flight t = 0" in t for _, t in res.events), res.message
    assert res.status in ("completed", "failsafe"), res.message
    if res.status == "failsafe":
        assert "WATCHDOG" in res.message or "left OFFBOARD" in res.message
    assert not ap.armed and ap.landed                             # either way: down and disarmed


class DelayJitter:
    """Delays what a side writes by d +- j (uniform, seeded): late and reordered packets."""

    def __init__(self, d, j, seed):
        self.d, self.j, self.rng, self.loop, self.inner = d, j, random.Random(seed), None, None
        self.reordered = 0
        self._last_due = 0.0

    def wrap(self, t):
        self.inner = t
        ft = FaultyTransport(t, tx_hook=self.tx)
        orig = ft.attach

        def attach(loop):
            self.loop = loop
            orig(loop)
        ft.attach = attach
        return ft

    def tx(self, data):
        if self.loop is None:
            return [data]
        delay = max(0.0, self.d + self.rng.uniform(-self.j, self.j))
        due = self.loop.time() + delay
        if due < self._last_due:
            self.reordered += 1
        self._last_due = max(self._last_due, due)
        self.loop.call_later(delay, self.inner.write, data)
        return []


def test_delay_jitter_and_reordering_in_real_time_are_survived(tmp_path):
    # 3 ms +- 2.5 ms each way: states and commands overtake each other
    up, down = DelayJitter(0.003, 0.0025, 5), DelayJitter(0.003, 0.0025, 6)
    cfg, sc, res, ap, app, fl = _fly(tmp_path, duration=4.0, realtime=True, plant_kwargs={},
                                     wrap_plant_transport=down.wrap, wrap_app_transport=up.wrap)
    assert down.reordered > 20 and up.reordered > 20
    assert res.status == "completed", res.message
    c = res.counters
    assert c["rx_out_of_order"] > 0 or ap.endpoints[0].counters.rx_out_of_order > 0
    assert not any(t.startswith("Failsafe") for _, t in ap.events)


class Once:
    """Calls ``fn(app, ap)`` once, at flight time t_s."""

    def __init__(self, t_s, fn):
        self.t_s, self.fn, self.app, self.done = t_s, fn, None, False

    def on_row(self, rec, i):
        if not self.done and rec.t[i] >= self.t_s:
            self.done = True
            self.fn(self.app, self.app.truth_source.plant_half.__self__)


def test_a_one_datagram_hijack_and_port_stealing_change_nothing(tmp_path):
    seen = {}

    def attack(app, ap):
        thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        thief.bind(("127.0.0.1", 0))
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(m)
        plant_port = ap.endpoints[0].transport.local
        app_port = app.link.ep.transport.local
        for where in (plant_port, app_port):                  # one datagram each way: would redirect the output
            thief.sendto(hb, where)
        for where in (plant_port, app_port):                  # and no second socket gets either port
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            try:
                s.bind(where)
                seen.setdefault("stolen", []).append(where)
            except OSError as e:
                seen.setdefault("refused", []).append(e.errno)
            s.close()
        seen["thief"] = thief
    once = Once(2.0, attack)
    cfg, sc, res, ap, app, fl = _fly(tmp_path, sinks=[once], on_app=lambda a: setattr(once, "app", a))
    thief = seen.pop("thief")
    thief.setblocking(False)
    try:
        got = len(thief.recv(65535))
    except BlockingIOError:
        got = 0
    thief.close()
    assert got == 0 and "stolen" not in seen and seen["refused"] == [errno.EADDRINUSE] * 2
    assert res.status == "completed", res.message
    assert ap.endpoints[0].counters.rx_foreign == 1 and res.counters["rx_foreign"] == 1
    assert_same_flight(run_inproc(cfg, sc).summary, summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0))


class Poison:
    """Once, after n packets of a type, a copy of one with the signing timestamp
    set to 2^48 - 2 (same link id and source, no key)."""

    def __init__(self, mid, after):
        self.mid, self.after, self.n, self.sent = mid, after, 0, 0

    def __call__(self, datagrams):
        out = []
        for d in datagrams:
            out.append(d)
            if msgid(d) == self.mid:
                self.n += 1
                if self.n in (self.after, self.after + 1) and len(d) > 13:
                    b = bytearray(d)
                    ts = 2 ** 48 - 2
                    b[-12:-6] = struct.pack("<IH", ts & 0xFFFFFFFF, ts >> 32)
                    out.append(bytes(b))
                    self.sent += 1
        return out


def test_a_signing_poison_at_both_ends_is_rejected_and_the_signed_flight_is_unchanged(tmp_path):
    at_app, at_plant = Poison(ODOM, 300), Poison(ACT, 300)
    cfg, sc, res, ap, app, fl = _fly(tmp_path, duration=4.0, signing_key=KEY,
                                     wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=at_app),
                                     wrap_plant_transport=lambda t: FaultyTransport(t, rx_hook=at_plant))
    assert at_app.sent == 2 and at_plant.sent == 2
    assert res.status == "completed", res.message
    assert res.counters["rx_bad_signature"] == 2 and ap.endpoints[0].counters.rx_bad_signature == 2
    assert fl.link["bad_signature"][-1] == 2
    assert_same_flight(run_inproc(cfg, sc).summary, summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0))


class Garbage:
    """A random datagram after every k-th packet (half of them open a frame they never finish)."""

    def __init__(self, k, seed):
        self.k, self.rng, self.n, self.sent = k, random.Random(seed), 0, 0

    def __call__(self, datagrams):
        out = []
        for d in datagrams:
            out.append(d)
            self.n += 1
            if self.n % self.k == 0:
                g = os.urandom(self.rng.randrange(1, 120))
                out.append(bytes([0xFD, self.rng.randrange(30, 256)]) + g if self.sent % 2 else g)
                self.sent += 1
        return out


def test_garbage_at_both_ends_loses_no_state_and_flies_the_same_flight(tmp_path):
    # one random datagram per 5 packets: ~50 per second of state stream at 250 Hz, and more
    at_app, at_plant = Garbage(5, 7), Garbage(5, 8)
    cfg, sc, res, ap, app, fl = _fly(tmp_path, duration=4.0,
                                     wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=at_app),
                                     wrap_plant_transport=lambda t: FaultyTransport(t, rx_hook=at_plant))
    assert at_app.sent > 200 and at_plant.sent > 200
    assert res.status == "completed", res.message
    assert app.stats["lost"] == 0 and fl.link["lost"][-1] == 0
    assert res.counters["rx_truncated"] + res.counters["rx_garbage_bytes"] > 0
    assert_same_flight(run_inproc(cfg, sc).summary, summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0))


def test_garbage_on_the_gcs_port_changes_nothing_in_a_lockstep_flight(tmp_path):
    rng = random.Random(9)
    state = {}

    def add_gcs(app):
        from offboard.mavlink.transports import UdpTransport
        ap = app.truth_source.plant_half.__self__
        g = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))
        ap.add_link(g, "gcs", name="gcs")
        state["port"] = g.local
        state["sock"] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class Spray:
        def on_row(self, rec, i):
            if "sock" in state and i % 2 == 0:
                f = bytearray(mav.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
                              .pack(mav.MAVLink(None, 255, 190)))
                f[rng.randrange(1, len(f))] ^= 1 << rng.randrange(8)       # a mutated forced DISARM
                state["sock"].sendto(bytes(f) + os.urandom(rng.randrange(0, 20)), state["port"])
    cfg, sc, res, ap, app, fl = _fly(tmp_path, duration=4.0, sinks=[Spray()], on_app=add_gcs)
    state["sock"].close()
    g = ap.endpoints[1].counters
    assert g.rx_bad_crc + g.rx_bad_packets + g.rx_truncated + g.rx_packets > 100
    assert res.status == "completed", res.message
    assert_same_flight(run_inproc(cfg, sc).summary, summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0))
