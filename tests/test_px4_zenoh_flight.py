"""Flights over PX4's zenoh bridge: the same flight as in process, PX4's
failsafe on offboard loss, a ROS 2 style subscriber sees the plant, and bad
input on the wire is counted and survived at both ends."""
from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import numpy as np
import pytest
import zenoh

from offboard.config import load_config
from offboard.mission import load_scenario
from offboard.px4_zenoh.messages import ATTACHMENT, parse_entity_token, parse_key, registry
from sitl.inproc import run_inproc
from sitl.linked import _free_tcp_port, fly_linked, run_sim

from test_link_sim import assert_same_flight

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]
REG = registry()


def _session(connect):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([connect]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


@pytest.fixture(scope="module")
def paper_sim():
    return load_config(None, ["telemetry.enabled=false"]), load_scenario("paper-sim", ["scenario.duration_s=7.5"])


def test_lockstep_flight_over_zenoh_equals_the_in_process_flight(paper_sim):
    inproc = run_inproc(*paper_sim)
    linked = run_sim(*paper_sim, transport="zenoh")
    s = linked.summary
    assert s["transport"] == "zenoh" and s["lockstep"] is True and s["link"]["app_status"] == "completed"
    assert_same_flight(inproc.summary, s)
    n = inproc.record.n
    for f in ("t", "meas", "out"):
        assert (linked.record.view(f)[:n] == inproc.record.view(f)).all(), f
    for side in [s["link"]["app"]] + s["link"]["plant"]:
        assert side["rx_bad_packets"] == side["rx_invalid"] == side["rx_version_mismatch"] == 0
        assert side["rx_duplicate"] == side["rx_out_of_order"] == 0
    assert s["link"]["plant"][0]["by_type"]["offboard_control_mode"] > 7.5 * 2      # PX4 needs >= 2 Hz


class _Cut:
    """A sink that stops what the app publishes once the flight reaches t_cut
    (``only``: just those message types)."""

    def __init__(self, t_cut, only=None):
        self.t_cut, self.only = t_cut, only
        self.app = None
        self.t_last = None

    def on_app(self, app):
        self.app = app

    def on_row(self, rec, i):
        if rec.t[i] >= self.t_cut and self.t_last is None:
            self.t_last = rec.t[i]
            ep = self.app.link
            orig = ep._publish

            def publish(pub, typ, msg, trailing_like_px4=False, orig=orig):
                if self.only is None or typ in self.only:
                    ep.counters.tx_dropped += 1
                    return False
                return orig(pub, typ, msg, trailing_like_px4)
            ep._publish = publish


def _fly_cut(only=None, duration=10.0, t_cut=7.0):
    cfg = load_config(None, ["telemetry.enabled=false"])
    sc = load_scenario("paper-sim", [f"scenario.duration_s={duration}"])
    cut = _Cut(t_cut, only)
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "zenoh", sinks=[cut], on_app=cut.on_app, plant_settle_s=30.0))
    return res, ap, cut, cfg


def _assert_px4_failsafe(res, ap, cut, cfg):
    """PX4's offboard-loss failsafe (sitl/autopilot/commander.py): at COM_OF_LOSS_T,
    COM_OBL_RC_ACT's action (default Position, without RC: Return), landed, disarmed."""
    t_run0 = ap._run_start_us * 1e-6
    lost = [t for t, text in ap.events if text.startswith("Failsafe activated")]
    assert len(lost) == 1
    assert cut.t_last < lost[0] - t_run0 <= cut.t_last + cfg.link.offboard_timeout_s + 2 * ap.Ts
    texts = [t for _, t in ap.events]
    i_fs = next(i for i, t in enumerate(texts) if t.startswith("mode AUTO_RTL (failsafe)"))
    i_landed = next(i for i, t in enumerate(texts) if t == "Landing detected")
    i_disarm = next(i for i, t in enumerate(texts) if t.startswith("Disarmed"))
    assert i_fs < i_landed < i_disarm
    assert not ap.armed and ap.landed and ap.plant.on_ground
    assert res.status == "failsafe" and "left OFFBOARD" in res.message and "AUTO_RTL" in res.message


def test_losing_the_app_mid_contact_over_zenoh_hands_over_to_the_failsafe():
    _assert_px4_failsafe(*_fly_cut())


def test_offboard_control_mode_is_what_keeps_px4_in_offboard_not_the_motor_stream():
    res, ap, cut, cfg = _fly_cut(only={"OffboardControlMode"})
    _assert_px4_failsafe(res, ap, cut, cfg)
    # the rotor commands kept coming after the cut: they alone did not keep offboard alive
    assert res.counters["tx_packets"] > 0


class _Observer:
    """A ROS 2 style subscriber: plain zenoh, wildcard keys, on the plant's endpoint."""

    def __init__(self, connect):
        self.s = _session(connect)
        self.samples = []
        self.lock = threading.Lock()
        self.sub = self.s.declare_subscriber("*/fmu/out/**", self._on)

    def _on(self, sample):
        att = sample.attachment
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(),
                                 None if att is None else att.to_bytes()))

    def tokens(self):
        return [str(r.ok.key_expr) for r in self.s.liveliness().get("@ros2_lv/**", timeout=2.0) if r.ok is not None]

    def close(self):
        self.sub.undeclare()
        self.s.close()


async def _plant_for(seconds, body):
    """A lockstep plant with its zenoh bridge on a free TCP port; ``body(endpoint, ap)`` runs in a thread."""
    from sitl.autopilot import Autopilot
    from sitl.zenoh_bridge import add_zenoh_bridge
    cfg = load_config(None, ["telemetry.enabled=false"])
    ap = Autopilot(cfg, load_scenario("paper-sim"), lockstep=True)
    port = _free_tcp_port()
    ep = add_zenoh_bridge(ap, listen=[f"tcp/127.0.0.1:{port}"])
    task = asyncio.get_running_loop().create_task(ap.run())
    try:
        return await asyncio.wait_for(asyncio.to_thread(body, f"tcp/127.0.0.1:{port}", ap), seconds), ep
    finally:
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass


def test_a_ros2_style_wildcard_subscriber_sees_the_plant_as_a_px4():
    def body(endpoint, ap):
        obs = _Observer(endpoint)
        try:
            time.sleep(1.5)
            return obs.tokens(), list(obs.samples)
        finally:
            obs.close()
    (tokens, samples), ep = asyncio.run(_plant_for(30, body))
    keys = {k for k, _, _ in samples}
    for topic in ("vehicle_odometry", "vehicle_status", "vehicle_land_detected"):
        assert REG.key(topic) in keys, topic
    for k, payload, att in samples:
        dk = parse_key(k)
        typ = dk.type
        assert dk.type_hash == REG.hashes[typ]
        assert payload[:4] == b"\x00\x01\x00\x00"
        assert len(payload) == 4 + REG.struct_size[typ] + 24 > len(REG.encode(typ, REG.new(typ)))
        assert att is not None and len(att) == ATTACHMENT.size == 33
    odo = [(p, a) for k, p, a in samples if "vehicle_odometry" in k]
    seqs = [ATTACHMENT.unpack(a)[0] for _, a in odo]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))           # one sequence per publisher, no gaps
    # a second decoder (struct, XCDR1) reads the plant's odometry: NED pose, body-FRD velocity
    p = odo[-1][0]
    ts, tss = struct.unpack_from("<QQ", p, 4)
    pose_frame = p[4 + 16]
    pos = struct.unpack_from("<3f", p, 4 + 20)
    q = struct.unpack_from("<4f", p, 4 + 32)
    # timestamp = publication, timestamp_sample = the sample's time (no latency set: < 1 ms apart)
    assert 0 < tss <= ts < tss + 1000 and pose_frame == 1 and p[4 + 48] == 3
    assert abs(np.linalg.norm(q) - 1) < 1e-6 and abs(pos[2] - ap_z(ep)) < 1.0
    ents = [e for e in map(parse_entity_token, tokens) if e is not None]
    mp = {e.topic_path for e in ents if e.kind == "MP"}
    ms = {e.topic_path for e in ents if e.kind == "MS"}
    assert {"fmu/out/vehicle_odometry", "fmu/out/vehicle_status", "fmu/out/vehicle_command_ack",
            "fmu/out/vehicle_land_detected"} <= mp
    assert {"fmu/in/actuator_motors", "fmu/in/offboard_control_mode", "fmu/in/vehicle_command"} <= ms
    assert any("/0/0/NN/%/%/px4_" in t for t in tokens)


def ap_z(ep):
    return float(ep._odom.position[2])


def test_garbage_on_the_plants_topics_is_counted_and_the_plant_keeps_publishing():
    def body(endpoint, ap):
        s = _session(endpoint)
        try:
            time.sleep(0.8)
            k = REG.key("actuator_motors")
            good = REG.encode("ActuatorMotors", REG.new("ActuatorMotors"))
            nan = REG.new("ActuatorMotors")
            nan.control[:] = np.nan
            for payload in (b"", b"\x00\x01", b"\x00\x03\x00\x00" + good[4:], good[:20], good + bytes(300)):
                s.put(k, payload)
            s.put(k, REG.encode("ActuatorMotors", nan))
            s.put(k.rsplit("/", 1)[0] + "/RIHS01_" + "12" * 32, good)
            s.put(REG.key("vehicle_command"), b"\x00\x01\x00\x00garbage")
            # a command, the same again, then an older one
            m = REG.new("ActuatorMotors")
            for tu in (5000, 5000, 1000):
                m.timestamp_sample = tu
                m.control[:6] = 0.1
                s.put(k, REG.encode("ActuatorMotors", m))
            time.sleep(0.8)
            n0 = ap.steps_total, len(ap.events)
            return n0
        finally:
            s.close()
    _, ep = asyncio.run(_plant_for(30, body))
    c = ep.counters
    assert c.rx_bad_packets == 6          # short x3, wrong encapsulation, truncated, oversize... and the command
    assert c.rx_version_mismatch == 1
    assert c.rx_invalid >= 1              # NaN rotor commands (counted by the autopilot)
    assert c.rx_duplicate == 1 and c.rx_out_of_order == 1   # counted by the autopilot, as over MAVLink
    assert c.handler_errors == 0 and ep.node.handler_errors == 0
    assert ep._pub["vehicle_odometry"].sent > 100


def test_bad_states_duplicates_and_reorders_at_the_app_are_counted_and_the_flight_completes():
    cfg = load_config(None, ["telemetry.enabled=false"])
    sc = load_scenario("paper-sim", ["scenario.duration_s=4.0"])
    injected = {"n": 0}
    stop = threading.Event()
    box = {}

    def inject(endpoint):
        s = _session(endpoint)
        last = []
        k = REG.key("vehicle_odometry")

        ours = set()                 # what this injector put: never taken as the vehicle's state

        def on(sample):
            b = sample.payload.to_bytes()
            if b not in ours:
                last.append(b)
        sub = s.declare_subscriber(k, on)
        try:
            while not stop.is_set():
                time.sleep(0.1)
                # only while the app flies: it still listens while it lands, so
                # every injection is counted (puts after it closed never are)
                if len(last) < 3 or getattr(box.get("app"), "stage", None) != "flight":
                    continue
                cur = REG.decode("VehicleOdometry", last[-1])
                old = REG.decode("VehicleOdometry", last[-2])
                bad_q = REG.decode("VehicleOdometry", last[-1])
                bad_q.q = np.float32([0.5, 0.0, 0.0, 0.0])
                bad_n = REG.decode("VehicleOdometry", last[-1])
                bad_n.position = np.float32([0.0, np.nan, 0.0])
                puts = [REG.encode("VehicleOdometry", m) for m in (bad_q, bad_n)]
                puts.append(b"\x00\x02\x00\x00" + last[-1][4:])
                ours.update(puts)
                for b in [REG.encode("VehicleOdometry", m) for m in (cur, old)] + puts:
                    s.put(k, b)
                injected["n"] += 1
        finally:
            sub.undeclare()
            s.close()

    def on_app(app):
        box["app"] = app
        box["t"] = threading.Thread(target=inject, args=(box["endpoint"],), daemon=True)
        box["t"].start()

    import sitl.zenoh_bridge as zb
    orig = zb.add_zenoh_bridge

    def add(ap, **kw):
        box["endpoint"] = kw["listen"][0]
        return orig(ap, **kw)
    zb.add_zenoh_bridge = add
    try:
        # real time: an injected copy of a state is a few periods old, not hundreds
        res, ap, app = asyncio.run(fly_linked(cfg, sc, "zenoh", realtime=True, on_app=on_app))
    finally:
        zb.add_zenoh_bridge = orig
        stop.set()
        box["t"].join(5)
    c = res.counters
    assert res.status == "completed" and injected["n"] > 5
    assert c["rx_bad_packets"] >= injected["n"] - 1
    assert c["rx_invalid"] >= 2
    assert c["rx_duplicate"] + c["rx_out_of_order"] >= 2
    assert res.n_flight == app.n_flight


def test_a_plant_speaking_px4_v1_18_flies_the_same_flight():
    cfg = load_config(None, ["telemetry.enabled=false"])
    sc = load_scenario("paper-sim", ["scenario.duration_s=3.0"])
    a = run_sim(cfg, sc, "zenoh")
    b = run_sim(load_config(None, ["telemetry.enabled=false", "px4_zenoh.px4_release=v1.18"]), sc, "zenoh")
    assert b.summary["link"]["app_status"] == "completed"
    assert_same_flight(a.summary, b.summary)
    assert b.summary["link"]["app"]["rx_version_mismatch"] == 0


def test_every_built_in_scenario_flies_over_zenoh_like_in_process():
    cfg = load_config(None, ["telemetry.enabled=false"])
    # paper-experiment: take-off from the ground, 100 Hz, noisy state; contact-10s: the sweep baseline
    for name, dur in (("paper-experiment", 3.0), ("contact-10s", 3.0)):
        sc = load_scenario(name, [f"scenario.duration_s={dur}"])
        a, b = run_inproc(cfg, sc), run_sim(cfg, sc, "zenoh")
        assert b.summary["link"]["app_status"] == "completed", name
        assert_same_flight(a.summary, b.summary)


class _AbortAt:
    def __init__(self, t):
        self.t, self.app, self.done = t, None, False

    def on_app(self, app):
        self.app = app

    def on_row(self, rec, i):
        if rec.t[i] >= self.t and not self.done:
            self.done = True
            self.app.request_abort("test: operator abort")


def test_an_operator_abort_over_zenoh_backs_off_lands_and_disarms():
    cfg = load_config(None, ["telemetry.enabled=false"])
    sc = load_scenario("paper-sim", ["scenario.duration_s=12.0"])
    ab = _AbortAt(7.0)
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "zenoh", sinks=[ab], on_app=ab.on_app, plant_settle_s=30.0))
    assert res.status == "aborted" and "landed and disarmed" in res.message
    assert not ap.armed and ap.landed and ap.plant.on_ground
    assert any("mode AUTO_LAND (commanded)" in t for _, t in ap.events)
    assert not any("offboard setpoints lost" in t for _, t in ap.events)     # commanded, not a failsafe


def test_real_time_flight_over_tcp_sessions_completes():
    cfg = load_config(None, ["telemetry.enabled=false"])
    sc = load_scenario("paper-sim", ["scenario.duration_s=2.0"])
    r = run_sim(cfg, sc, "zenoh", realtime=True)
    s = r.summary
    assert s["link"]["app_status"] == "completed" and s["lockstep"] is False
    assert s["link"]["app"]["rx_bad_packets"] == 0
