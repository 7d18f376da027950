"""The lockstep link's fast paths compute what the plain paths do: the
plant's one compiled call per period, the autopilot clock it keeps while
running, and the flight on uvloop's event loop against asyncio's."""
from __future__ import annotations

import numpy as np
import pytest

from offboard.app import eventloop
from offboard.config import load_config
from offboard.mavlink.codec import encode_odometry
from offboard.mission import effective_config, load_scenario
from sitl.autopilot.vehicle import Autopilot, vehicle_period
from sitl.linked import run_sim
from sitl.physics.sensors import FusedStateSensor
from sitl.world import make_plant


def _pair(noise_on: bool):
    sets = ["sensor.enabled=true"] if noise_on else []
    cfg = load_config(None, sets)
    sc = load_scenario("paper-sim")
    eff = effective_config(cfg, sc)
    return [(make_plant(eff, sc, None), FusedStateSensor(eff.sensor, eff.controller.rate_hz, 3)) for _ in range(2)], eff


@pytest.mark.parametrize("noise_on", [False, True])
@pytest.mark.parametrize("from_cmd", [True, False])
def test_one_compiled_period_of_the_vehicle_is_the_thrust_curve_the_physics_and_the_sensor_in_turn(from_cmd, noise_on):
    (a, sa), (b, sb) = _pair(noise_on)[0]
    Ts = 1.0 / 250.0
    n = max(1, int(round(Ts / a.h)))
    rng = np.random.default_rng(7)
    x_b, f_b = np.empty(13), np.empty(13)
    for k in range(300):                      # hover, then lopsided commands: the state moves
        cmd = np.clip(0.45 + 0.1 * rng.standard_normal(6), 0.0, 1.0) if k > 50 else np.full(6, 0.45)
        lam_in = np.asarray(a.hover_thrust(), float) * (1.0 + 0.05 * rng.standard_normal(6))
        # the plain path: one call per piece, as Autopilot stepped before
        lam = a.thrust_from_commands(cmd) if from_cmd else lam_in
        a.advance(lam, Ts)
        x_a = sa.measure(0.0, a.pos, a.vel, a.R, a.omega)
        f_a = np.empty(13)
        encode_odometry(x_a, f_a)
        fresh_a = sa.fresh
        # the fused call
        noise = sb.rng.standard_normal(12) if sb.cfg.enabled else np.zeros(12)
        fresh_b, total = vehicle_period(cmd, b.curve_k, b.ps, n, Ts / n, b.q, b.J, b.J_inv, b.M, b.r_tip, b.feet,
                                        b.walls, b.truth, sb.state, sb.params, f_b,
                                        from_cmd, np.empty(6) if from_cmd else lam_in.copy(), noise, x_b)
        assert fresh_b == fresh_a
        assert np.array_equal(a.ps, b.ps) and np.array_equal(a.truth, b.truth)
        assert np.array_equal(x_a, x_b)
        if fresh_a:
            assert np.array_equal(f_a, f_b)
        assert total == sum(a.rotor_thrust.tolist())


def test_the_running_autopilot_clock_is_the_start_plus_k_periods_rounded_at_any_rate():
    """now_us() while running is kept as k moves: start + round(k Ts) in us,
    also where Ts is no whole number of us (300 Hz)."""
    cfg = load_config(None, ["controller.rate_hz=300"])
    ap = Autopilot(cfg, load_scenario("paper-sim"), lockstep=True)
    ap.commander.armed = True
    ap._start_running()
    start = ap._run_start_us
    assert ap.now_us() == start
    for k in range(1, 400):
        ap._step()
        assert ap.k == k and ap.now_us() == start + int(round(k * ap.Ts * 1e6))


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_lockstep_flight_is_the_same_flight_on_uvloop_and_on_asyncios_loop(monkeypatch):
    pytest.importorskip("uvloop")
    cfg, sc = load_config(), load_scenario("paper-sim", ["scenario.duration_s=7.5"])
    assert eventloop.loop_name() == "uvloop"
    fast = run_sim(cfg, sc, "udp")
    monkeypatch.setattr(eventloop, "USE_UVLOOP", False)
    assert eventloop.loop_name() == "asyncio"
    plain = run_sim(cfg, sc, "udp")
    n = fast.record.n
    assert n == plain.record.n and n >= int(7.5 * 250)
    for name in ("t", "phase", "meas", "ref", "out", "truth"):
        a, b = fast.record.view(name), plain.record.view(name)
        assert a.tobytes() == b.tobytes(), name


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_the_flight_record_holds_the_landing_without_growing():
    """The rows recorded while the autopilot lands and disarms fit the room
    the record was given at the start: no copy of the flight while landing."""
    import offboard.flight as flight
    grows = []
    real = flight.FlightRecord._alloc

    def alloc(self, cap):
        grows.append(cap)
        real(self, cap)

    cfg, sc = load_config(), load_scenario("paper-sim", ["scenario.duration_s=5"])
    try:
        flight.FlightRecord._alloc = alloc
        res = run_sim(cfg, sc, "udp")
    finally:
        flight.FlightRecord._alloc = real
    s = res.summary
    assert s["verdict"] == "completed" and s["link"]["app_status"] == "completed"
    rec = res.record
    assert rec.n > int(5.0 * 250) + 250            # the flight, the exit hold and landing rows
    assert grows == [rec.cap]                      # allocated once, at the start
