"""Telemetry: message encoding, the zenoh publisher/subscriber, `hexa telemetry echo`."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from dataclasses import fields
from pathlib import Path

import pytest
from conftest import ctrl_c
import zenoh

from offboard.telemetry import (
    SCHEMA_VERSION, TOPICS, DecodeError, Energy, Force, Rotors, State, Status,
    TelemetryPublisher, TelemetrySettings, TelemetrySubscriber, decode, encode, parse_key,
)
from offboard.telemetry.bench import free_port
from offboard.telemetry.echo import echo_main

REPO = Path(__file__).resolve().parents[1]
NAN = math.nan


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def sample_messages(t: float = 12.5) -> list:
    return [
        State(t, (0.25, -1.5, -2.0), (0.9238795, 0.0, 0.0, 0.3826834), (0.1, 0.0, -0.05),
              (0.01, -0.02, 0.3)),
        Force(t, 10.0, 9.87, 10.02, True),
        Energy(t, 98.5, 91.0, 101.0, 0.42, 0.05, 1, 0, -0.013),
        Rotors(t, (6.1, 6.3, 15.9, 6.0, 6.2, 6.4), (0.38, 0.39, 1.0, 0.37, 0.39, 0.4), 16.0,
               0b000100),
        Status(t, "hexa1", "OFFBOARD", True, "regulate", False, 250.0, 1.8, 3, 1, 4.2),
    ]


def same(a, b) -> bool:
    """Field-wise equality treating NaN == NaN and tuples == lists."""
    if type(a) is not type(b):
        return False
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        xs = list(x) if isinstance(x, (tuple, list)) else [x]
        ys = list(y) if isinstance(y, (tuple, list)) else [y]
        if len(xs) != len(ys):
            return False
        for p, q in zip(xs, ys):
            if isinstance(p, float) and math.isnan(p):
                if not (isinstance(q, float) and math.isnan(q)):
                    return False
            elif p != q:
                return False
    return True


def wait_until(pred, timeout=5.0, step=0.02):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


# ---------------------------------------------------------------------------
# Encoding
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: m.TOPIC)
def test_every_message_round_trips_through_encode_and_decode(msg):
    data = encode(msg)
    assert data[0] == SCHEMA_VERSION
    back = decode(msg.TOPIC, data)
    assert same(msg, back), (msg, back)


def test_nan_fields_used_on_real_hardware_survive_the_round_trip():
    f = decode("force", encode(Force(1.0, 5.0, 4.9, NAN, False)))
    e = decode("energy", encode(Energy(1.0, 100, 95, 101, 0, 0, 0, 0, NAN)))
    assert math.isnan(f.f_true) and math.isnan(e.excess_J)


def test_status_strings_round_trip_as_utf8_and_overlong_ones_are_truncated():
    s = decode("status", encode(Status(1.0, "hexa-β", "OFFBOARD", False, "x" * 400, True)))
    assert s.vehicle_id == "hexa-β" and s.mode == "OFFBOARD" and s.failsafe is True
    assert s.phase == "x" * 255


def test_payloads_are_compact():
    sizes = {m.TOPIC: len(encode(m)) for m in sample_messages()}
    assert sizes["state"] == 2 + 14 * 8
    assert max(sizes.values()) <= 128


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: m.TOPIC)
def test_every_truncation_of_a_payload_is_a_clean_decode_error(msg):
    data = encode(msg)
    for n in range(len(data)):
        with pytest.raises(DecodeError):
            decode(msg.TOPIC, data[:n])
    with pytest.raises(DecodeError):
        decode(msg.TOPIC, data + b"\x00")


def test_garbage_foreign_version_wrong_topic_and_bad_utf8_are_clean_decode_errors():
    import random
    rng = random.Random(7)
    state = encode(sample_messages()[0])
    status = encode(sample_messages()[4])
    bad = [b"", b"\xff", bytes([SCHEMA_VERSION + 1]) + state[1:], state[:1] + b"\x09" + state[2:]]
    bad += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))) for _ in range(300)]
    for topic in TOPICS:
        for data in bad:
            try:
                decode(topic, data)
            except DecodeError:
                pass            # the only acceptable failure
    with pytest.raises(DecodeError, match="'state' message"):
        decode("force", state)
    with pytest.raises(DecodeError, match="unknown topic"):
        decode("wrench", state)
    broken = bytearray(status)
    broken[struct.calcsize("<BBd??ddIId") + 1] = 0xFF     # first byte of vehicle_id
    with pytest.raises(DecodeError, match="UTF-8"):
        decode("status", bytes(broken))


def test_keys_parse_to_vehicle_and_topic_and_foreign_keys_are_rejected():
    assert parse_key("hexa/hexa1/state") == ("hexa1", "state")
    for key in ("hexa/hexa1", "other/hexa1/state", "hexa/a/b/c", "hexa//state"):
        with pytest.raises(DecodeError):
            parse_key(key)


def test_settings_reject_bad_mode_vehicle_id_and_rates():
    with pytest.raises(ValueError, match="mode"):
        TelemetrySettings(mode="router")
    for vid in ("", "a/b", "hexa*", " hexa1"):
        with pytest.raises(ValueError, match="vehicle id"):
            TelemetrySettings(vehicle_id=vid)
    with pytest.raises(ValueError, match="topic"):
        TelemetrySettings(topic_rate_hz={"wrench": 10})
    with pytest.raises(ValueError):
        TelemetrySettings(max_rate_hz=-1)
    assert TelemetrySettings(listen="tcp/127.0.0.1:1,tcp/127.0.0.1:2").listen == \
        ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]


# ---------------------------------------------------------------------------
# Publisher / subscriber in one process
# ---------------------------------------------------------------------------

def test_publish_never_raises_on_malformed_messages_and_counts_them(caplog):
    with TelemetryPublisher(vehicle_id="bad", listen=[endpoint()], max_rate_hz=0) as pub:
        assert pub.publish(State(pos=(1.0, 2.0))) is False         # short vector
        assert pub.publish(Force(f_cmd="ten")) is False             # not a number
        assert pub.publish("not a message") is False
        assert pub.publish(None) is False
        assert pub.errors == 4
        assert pub.publish(State()) is True
    warnings = [r for r in caplog.records if "encode error" in r.getMessage()]
    assert len(warnings) == 1                                   # one warning, then counted
    assert pub.publish(State()) is False                        # closed: no-op, no raise


def test_close_is_idempotent_and_undeclares_the_liveliness_token():
    ep = endpoint()
    with TelemetrySubscriber(connect=[ep]) as sub:
        pub = TelemetryPublisher(vehicle_id="v-close", listen=[ep])
        assert wait_until(lambda: "v-close" in sub.vehicles())
        pub.close()
        pub.close()
        assert not pub.active
        assert wait_until(lambda: "v-close" not in sub.vehicles())
    sub.close()


def test_disabled_publisher_opens_no_session_and_ignores_publishes():
    pub = TelemetryPublisher(vehicle_id="off", enabled=False)
    assert not pub.active and pub._session is None
    assert pub.publish(State()) is False
    pub.close()


def test_rate_decimation_limits_each_topic_independently():
    with TelemetryPublisher(vehicle_id="dec", listen=[], max_rate_hz=20.0,
                            topic_rate_hz={"force": 0}) as pub:
        end = time.monotonic() + 0.5
        n_state = n_force = 0
        while time.monotonic() < end:
            n_state += pub.publish(State())
            n_force += pub.publish(Force())
            time.sleep(0.001)
        assert 5 <= n_state <= 12, n_state          # ~20 Hz over 0.5 s, never more
        assert n_force > 100                        # no decimation for force
        assert pub.decimated > 100


def test_publish_costs_microseconds_on_the_callers_thread():
    with TelemetryPublisher(vehicle_id="fast", listen=[endpoint()], max_rate_hz=0) as pub:
        msg = sample_messages()[0]
        dts = []
        for i in range(3000):
            t0 = time.perf_counter_ns()
            pub.publish(msg)
            dts.append(time.perf_counter_ns() - t0)
            if i % 50 == 0:
                time.sleep(0.0002)
        dts.sort()
    assert dts[len(dts) // 2] < 20_000      # target 5 us; generous for loaded CI


def test_full_queue_drops_oldest_and_counts_instead_of_blocking():
    with TelemetryPublisher(vehicle_id="q", listen=[], max_rate_hz=0, queue_size=8) as pub:
        pub._wake.set = lambda: None        # freeze the worker's wake-up: queue fills
        pub._wake.is_set = lambda: True
        for _ in range(100):
            assert pub.publish(State()) is True
        assert len(pub._q) == 8 and pub.dropped >= 92 - 8


def test_subscriber_counts_and_skips_malformed_samples_and_keeps_receiving():
    ep = endpoint()
    got = []
    with TelemetrySubscriber(connect=[ep], callback=got.append) as sub, \
            zenoh.open(_raw_config(listen=[ep])) as raw:
        def send_round():          # repeat until the subscription has propagated
            for payload in (b"", b"\x01", b"\xff" * 40, encode(sample_messages()[1])):
                raw.put("hexa/evil/state", payload)      # force payload on state key: bad
            raw.put("hexa/evil/wrench", b"future topic")  # unknown topic: skipped
            raw.put("hexa/evil/force", encode(sample_messages()[1]))
            time.sleep(0.05)
            return got and sub.bad_packets >= 4

        assert wait_until(send_round, timeout=10)
        assert wait_until(lambda: sub.unknown >= 1)
        assert {r.topic for r in got} == {"force"} and got[0].vehicle_id == "evil"


def _raw_config(listen=(), connect=()):
    c = zenoh.Config()
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def test_subscriber_callback_exceptions_are_counted_not_fatal():
    ep = endpoint()
    seen = []

    def cb(r):
        seen.append(r)
        raise RuntimeError("consumer bug")

    with TelemetrySubscriber(connect=[ep], callback=cb) as sub, \
            TelemetryPublisher(vehicle_id="cb", listen=[ep], max_rate_hz=0) as pub:
        def send_round():
            for m in sample_messages():
                pub.publish(m)
            time.sleep(0.05)
            return {r.topic for r in seen} == set(TOPICS)

        assert wait_until(send_round, timeout=10)
        assert wait_until(lambda: sub.callback_errors == len(seen))


def test_publisher_on_a_taken_port_falls_back_and_stays_visible_on_that_port():
    ep = endpoint()
    with TelemetrySubscriber(connect=[ep], key="hexa/*/state") as sub, \
            TelemetryPublisher(vehicle_id="first", listen=[ep], max_rate_hz=0) as a, \
            TelemetryPublisher(vehicle_id="second", listen=[ep], max_rate_hz=0) as b:
        assert a.listen_endpoints == [ep]
        assert b.active and b.listen_endpoints != [ep]
        assert wait_until(lambda: sub.vehicles() == ["first", "second"])
        seen = set()

        def both():
            a.publish(State(1.0))
            b.publish(State(2.0))
            r = sub.get(timeout=0.05)
            if r:
                seen.add(r.vehicle_id)
            return seen == {"first", "second"}

        assert wait_until(both, timeout=5)


def test_publisher_survives_a_port_held_by_a_non_zenoh_program():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        pub = TelemetryPublisher(vehicle_id="squatted", listen=[ep])
        assert pub.active and pub.publish(State()) is True
        t0 = time.monotonic()
        pub.close()
        assert time.monotonic() - t0 < 3.0


def test_client_mode_without_a_router_falls_back_to_peer_instead_of_crashing():
    pub = TelemetryPublisher(vehicle_id="cl", mode="client", connect=[endpoint()])
    assert pub.active and pub.publish(State()) is True
    pub.close()


def test_subscriber_iterator_ends_when_closed():
    sub = TelemetrySubscriber(connect=[endpoint()])
    assert sub.get(timeout=0.05) is None
    sub.close()
    assert list(sub) == []


# ---------------------------------------------------------------------------
# Across processes
# ---------------------------------------------------------------------------

SUBSCRIBER_CHILD = textwrap.dedent("""
    import json, sys, time
    from offboard.telemetry import TelemetrySubscriber
    topics = {}
    with TelemetrySubscriber(connect=[sys.argv[1]]) as sub:
        print("ready", flush=True)
        end = time.monotonic() + 15
        while time.monotonic() < end and len(topics) < 5:
            r = sub.get(timeout=0.1)
            if r is not None:
                topics[r.topic] = [r.vehicle_id, r.msg.t]
        print(json.dumps({"topics": topics, "vehicles": sub.vehicles()}), flush=True)
""")


def test_subscriber_in_another_process_receives_every_topic():
    ep = endpoint()
    with TelemetryPublisher(vehicle_id="xproc", listen=[ep], max_rate_hz=0) as pub:
        child = subprocess.Popen([sys.executable, "-c", SUBSCRIBER_CHILD, ep],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 env=child_env(), cwd=REPO)
        try:
            assert child.stdout.readline().strip() == "ready"
            end = time.monotonic() + 15
            while child.poll() is None and time.monotonic() < end:
                for m in sample_messages(3.25):
                    pub.publish(m)
                time.sleep(0.02)
            out, err = child.communicate(timeout=10)
        finally:
            if child.poll() is None:
                child.kill()
    assert child.returncode == 0, err
    doc = json.loads(out.strip().splitlines()[-1])
    assert sorted(doc["topics"]) == sorted(TOPICS)
    assert all(v == ["xproc", 3.25] for v in doc["topics"].values())
    assert doc["vehicles"] == ["xproc"]


SLOW_SUBSCRIBER_CHILD = textwrap.dedent("""
    import json, sys, time, zenoh
    c = zenoh.Config()
    c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
    c.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(c)
    n = [0]
    stop = [False]
    def slow(sample):            # a consumer that sleeps in zenoh's callback
        n[0] += 1
        if not stop[0]:
            time.sleep(0.05)
    sub = s.declare_subscriber("hexa/**", slow)
    print("ready", flush=True)
    sys.stdin.readline()
    stop[0] = True
    sub.undeclare()
    s.close()
    print(n[0], flush=True)
""")


def _publish_loop(pub, n=3000):
    """Publish like a 1 kHz-ish control loop; return (elapsed s, worst call s)."""
    msgs = sample_messages()
    worst = 0.0
    t_start = time.perf_counter()
    for i in range(n):
        t0 = time.perf_counter()
        pub.publish(msgs[i % 5])
        worst = max(worst, time.perf_counter() - t0)
        if i % 10 == 0:
            time.sleep(0.001)
    return time.perf_counter() - t_start, worst


def test_slow_subscriber_does_not_slow_the_publishers_caller():
    ep = endpoint()
    with TelemetryPublisher(vehicle_id="slowtest", listen=[ep], max_rate_hz=0) as pub:
        base_elapsed, base_worst = _publish_loop(pub)
        child = subprocess.Popen([sys.executable, "-c", SLOW_SUBSCRIBER_CHILD, ep],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, env=child_env(), cwd=REPO)
        try:
            assert child.stdout.readline().strip() == "ready"
            time.sleep(0.3)                     # let the subscription propagate
            slow_elapsed, slow_worst = _publish_loop(pub)
            sent_during = pub.sent
            out, err = child.communicate("\n", timeout=15)
        finally:
            if child.poll() is None:
                child.kill()
    assert child.returncode == 0, err
    assert int(out.strip()) >= 1                      # the slow consumer did get samples
    assert slow_elapsed < 3 * base_elapsed + 0.2, (base_elapsed, slow_elapsed)
    assert slow_worst < 0.05, slow_worst              # no publish() call ever blocked 50 ms
    assert sent_during > 0


EXIT_CHILD = textwrap.dedent("""
    import sys, time
    from offboard.telemetry import TelemetryPublisher, TelemetrySubscriber, State
    how, ep = sys.argv[1], sys.argv[2]
    pub = TelemetryPublisher(vehicle_id="exit", listen=[ep], max_rate_hz=0)
    sub = TelemetrySubscriber(connect=[ep], callback=lambda r: None)   # callback subscriber
    pub.publish(State())
    print("ready", flush=True)
    if how == "loop":
        while True:
            pub.publish(State())
            time.sleep(0.01)
    if how == "raise":
        raise RuntimeError("boom")
    # how == "end": fall off the end WITHOUT close(): the atexit hook must close
""")


@pytest.mark.parametrize("how", ["end", "sigint", "raise"])
def test_process_using_publisher_and_subscriber_exits_promptly(how):
    ep = endpoint()
    child = subprocess.Popen([sys.executable, "-c", EXIT_CHILD,
                              "loop" if how == "sigint" else how, ep],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=child_env(), cwd=REPO)
    try:
        assert child.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        if how == "sigint":
            time.sleep(0.2)
            child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=8)
        assert time.monotonic() - t0 < 5
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    if how == "end":
        assert child.returncode == 0, err
    elif how == "sigint":
        assert child.returncode != 0 and "KeyboardInterrupt" in err
    else:
        assert child.returncode == 1 and "RuntimeError: boom" in err


# ---------------------------------------------------------------------------
# hexa telemetry echo
# ---------------------------------------------------------------------------

def test_echo_prints_one_json_line_per_sample_and_stops_after_count():
    ep = endpoint()
    with TelemetryPublisher(vehicle_id="echo1", listen=[ep], max_rate_hz=0) as pub:
        child = subprocess.Popen([sys.executable, "-m", "offboard.telemetry.echo", "echo1",
                                  "--connect", ep, "--count", "5", "--json"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 env=child_env(), cwd=REPO)
        try:
            end = time.monotonic() + 15
            while child.poll() is None and time.monotonic() < end:
                for m in sample_messages():
                    pub.publish(m)
                time.sleep(0.05)
            out, err = child.communicate(timeout=10)
        finally:
            if child.poll() is None:
                child.kill()
    assert child.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 5
    docs = [json.loads(line) for line in lines]
    assert all(d["vehicle"] == "echo1" and d["key"] == f"hexa/echo1/{d['topic']}" for d in docs)
    state = next((d for d in docs if d["topic"] == "state"), None)
    if state is not None:
        assert len(state["quat"]) == 4


def test_echo_exits_cleanly_with_code_0_on_ctrl_c():
    import zenoh
    from offboard.telemetry.zenoh_link import make_config
    ep = endpoint()
    peer = zenoh.open(make_config("peer", [ep], [], False))   # a vehicle's telemetry listens there
    try:
        child = subprocess.Popen([sys.executable, "-m", "offboard.telemetry.echo", "--connect", ep],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 env=child_env(), cwd=REPO)
        time.sleep(1.5)                 # importing + opening the session
        out, err = ctrl_c(child)
    finally:
        peer.close()
    assert child.returncode == 0
    assert "Traceback" not in err


def test_echo_human_format_and_bad_key_is_a_one_line_error(capsys):
    assert echo_main(["hexa/**/bad$$key", "--connect", endpoint()]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hexa telemetry echo: invalid key expression")
    from offboard.telemetry.echo import format_line
    from offboard.telemetry.zenoh_link import Received
    line = format_line(Received("hexa1", "force", Force(1.5, 10.0, 9.9, NAN, True), 0.0), False)
    assert line == "hexa/hexa1/force t=1.5 f_cmd=10 f_est=9.9 f_true=nan tracking_on=1"


def test_queued_without_a_wake_up_the_sender_sleeps_until_woken_then_sends_them_all():
    with TelemetryPublisher(vehicle_id="batch", listen=[], max_rate_hz=0) as pub:
        sets = []
        real_set = pub._wake.set
        pub._wake.set = lambda: (sets.append(1), real_set())
        for msg in sample_messages():
            assert pub.publish(msg, wake=False) is True
        assert sets == [] and len(pub._q) == len(sample_messages())     # queued, the sender asleep
        pub.wake()
        assert sets == [1]
        assert pub.flush(2.0) and pub.sent == len(sample_messages())
        pub.wake()                                                      # nothing queued: no wake-up
        assert sets == [1]


def test_the_telemetry_sink_wakes_its_sender_once_per_published_row():
    """A row of telemetry is five messages: one thread hand-off for the
    five, on the control thread's time, not one per message."""
    from offboard.config import load_config
    from offboard.flight import FlightRecord
    from offboard.mission import load_scenario
    from offboard.telemetry.sink import TelemetrySink

    class Recorder:
        def __init__(self):
            self.calls = []

        def publish(self, msg, wake=True):
            self.calls.append(("publish", type(msg).__name__, wake))
            return True

        def wake(self):
            self.calls.append(("wake",))

        def close(self):
            pass

    pub = Recorder()
    sink = TelemetrySink(load_config(), load_scenario("paper-sim"), publisher=pub)
    rec = FlightRecord(None, capacity=4)
    rec.append(0.0, 0, rec.meas[0], rec.ref[0], rec.out[0])
    sink.on_row(rec, 0)
    assert [c[0] for c in pub.calls] == ["publish"] * 5 + ["wake"]
    assert all(c[2] is False for c in pub.calls[:5])
    assert {c[1] for c in pub.calls[:5]} == {"State", "Force", "Energy", "Rotors", "Status"}
    pub.calls.clear()
    sink.on_row(rec, 0)                 # within the decimation period: nothing, and no wake-up
    assert pub.calls == []
