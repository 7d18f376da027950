"""The plant's half of a lockstep period does only what the simulated
autopilot needs, and each cut leaves the flight as it was: the plant's UDP
socket reads without kernel receive stamps (the app's keeps them), and
the flight log has every kernel it packs with loaded before the first row."""
from __future__ import annotations

import time

import numpy as np

from offboard.config import load_config
from offboard.mavlink.transports import UdpTransport
from offboard.mission import load_scenario
from sitl.linked import run_sim


def _exchange(stamps: bool):
    rx = UdpTransport(("127.0.0.1", 0), None, kernel_stamps=stamps)
    tx = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", rx.local[1]), learn_remote=False)
    try:
        before = time.time_ns()
        assert tx.write(b"\xfd" + bytes(20))
        for _ in range(200):
            got = rx.read(1)
            if got:
                return before, got[0], tx.local
            time.sleep(0.005)
        raise AssertionError("the datagram never arrived")
    finally:
        rx.close()
        tx.close()


def test_a_udp_transport_stamps_each_datagram_with_its_kernel_receive_time_unless_told_not_to():
    before, d, src = _exchange(True)
    assert before <= d.stamp_ns <= time.time_ns()          # CLOCK_REALTIME, from the kernel
    _, d, src = _exchange(False)
    assert d.stamp_ns == 0 and bytes(d) == b"\xfd" + bytes(20)
    assert d.src == ("127.0.0.1", src[1])                   # the sender is still known (udpin learns it)


def test_the_linked_plant_reads_unstamped_and_the_app_stamped_and_flies_the_same_flight():
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=2"])
    seen = {"plant": [], "app": []}

    def spy(name):
        def wrap(t):
            read, read_one = t.read, t.read_one

            def recording(limit=None):
                out = read(limit)
                seen[name].extend(getattr(d, "stamp_ns", 0) for d in out)
                return out

            def recording_one():          # the event loop's reader: one datagram a wake-up
                d = read_one()
                if d is not None:
                    seen[name].append(getattr(d, "stamp_ns", 0))
                return d
            t.read, t.read_one = recording, recording_one
            return t
        return wrap

    spied = run_sim(cfg, sc, "udp", wrap_plant_transport=spy("plant"), wrap_app_transport=spy("app"))
    plain = run_sim(cfg, sc, "udp")
    assert len(seen["plant"]) > 500 and not any(seen["plant"])
    assert len(seen["app"]) > 500 and all(seen["app"])
    assert spied.summary["verdict"] == plain.summary["verdict"] == "completed"
    n = spied.record.n
    assert n == plain.record.n
    for name in ("t", "meas", "out"):          # the same states in, the same commands out
        assert np.array_equal(getattr(spied.record, name)[:n].view(np.uint8),
                              getattr(plain.record, name)[:n].view(np.uint8))


_NO_LOAD_IN_FLIGHT = r"""
import sys, tempfile
import numba.core.dispatcher as D
from offboard.config import load_config
from offboard.mission import load_scenario
from offboard.flightlog.recorder import ULogSink
from sitl.inproc import run_inproc
from sitl.world import TRUTH
cfg = load_config()
sc = load_scenario("paper-sim", ["scenario.duration_s=1.5"])
sink = ULogSink(tempfile.mkdtemp() + "/f.ulg", cfg, sc, truth=TRUTH, lockstep=True)
loaded = []
orig = D.Dispatcher._compile_for_args
def spy(self, *a, **k):
    loaded.append(self.py_func.__module__ + "." + self.py_func.__name__)
    return orig(self, *a, **k)
D.Dispatcher._compile_for_args = spy
class Rows:                   # the recorder alone: the loop's own kernels are not its business
    def on_row(self, rec, i):
        n = len(loaded)
        sink.on_row(rec, i)
        if len(loaded) > n:
            print("LOADED", i, loaded[n:])
run_inproc(cfg, sc, sinks=[Rows()])
n = len(loaded)
sink.close()
print("CLOSE", loaded[n:])
"""


def test_the_flight_log_loads_every_kernel_it_packs_with_before_the_first_row():
    """A kernel loaded at the first batch is a cache load (or a compile) inside
    the flight: counted in its real-time factor, a stall in a real-time period.
    In a fresh interpreter (nothing loaded by other tests), the recorder fed a
    flight's rows (batches of many rows, the last of a few) and closed loads
    none."""
    import subprocess
    import sys
    from pathlib import Path
    r = subprocess.run([sys.executable, "-c", _NO_LOAD_IN_FLIGHT], capture_output=True, text=True, timeout=300,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "LOADED" not in r.stdout, r.stdout
    assert "CLOSE []" in r.stdout, r.stdout


def test_the_autopilots_hold_is_one_compiled_call_that_realises_the_documented_pd_wrench():
    """Judged by the airframe's own allocation matrix: the wrench M lam the
    hold's thrusts produce is gravity compensated, a position error asks
    m kp e, a velocity error m kd e_v (saturated at acc_max), a yaw error
    a restoring torque J wn^2 e; the landed vehicle idles."""
    from sitl.autopilot import Autopilot
    ap = Autopilot(load_config(), load_scenario("paper-sim"))
    nav, M = ap.nav, ap.nav.airframe.M
    g, m = nav.gains, nav.m
    x = np.zeros(13)
    x[2], x[3] = -1.0, 1.0                                  # 1 m up, level, at rest
    W = M @ nav.hold_thrust(x, x[0:3].copy(), np.zeros(3), 0.0)
    np.testing.assert_allclose(W, [0, 0, 0, 0, 0, -m * nav.g], atol=1e-9)
    e = np.array([0.1, -0.2, 0.05])                         # |kp e| < acc_max: linear
    W = M @ nav.hold_thrust(x, x[0:3] + e, np.zeros(3), 0.0)
    np.testing.assert_allclose(W[3:], m * (g.kp_1_s2 * e - [0, 0, nav.g]), atol=1e-9)
    ev = np.array([0.0, 0.3, 0.0])
    W = M @ nav.hold_thrust(x, x[0:3].copy(), ev, 0.0)
    np.testing.assert_allclose(W[3:], m * (g.kd_1_s * ev - [0, 0, nav.g]), atol=1e-9)
    far = np.array([10.0, 0.0, 0.0])                        # saturated at acc_max along the error
    W = M @ nav.hold_thrust(x, x[0:3] + far, np.zeros(3), 0.0)
    np.testing.assert_allclose(W[3:], m * (np.array([g.acc_max_m_s2, 0, 0]) - [0, 0, nav.g]), atol=1e-9)
    yaw = 0.1                                               # vee(0.5 (Rd^T R - R^T Rd)) = (0, 0, -sin yaw)
    W = M @ nav.hold_thrust(x, x[0:3].copy(), np.zeros(3), yaw)
    np.testing.assert_allclose(W[:3], [0, 0, g.att_wn_rad_s ** 2 * nav.J[2] * np.sin(yaw)], atol=1e-9)
    nav.landed = True
    x[2] = 0.0
    assert nav.hold_thrust(x, x[0:3].copy(), np.zeros(3), 0.0) is nav.idle
