"""Passivity judged on every interval (flight_logs/summary.py): the verdict is
the largest rise of the energy excess H_a(t) - H_a(0) - int P_env over ANY
interval, against a fixed tolerance; with a noisy fused state that tolerance
is a bound from the config and the mission, and the tank's booking error
behind it does not accumulate with the flight's length."""
import math

import numpy as np
import pytest

from flight_logs.summary import (PASSIVE_TOL_J, active_generation, booking_error_std, energy_excess,
                                 format_table, max_generation, passivity_tolerance_J)
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc


def fly(scenario, sets=()):
    cfg = load_config(sets=[s for s in sets if not s.startswith("scenario.")])
    sc = load_scenario(scenario, [s for s in sets if s.startswith("scenario.")])
    return run_inproc(cfg, sc)


def excess_of(r):
    tr = r.record.view("truth")
    return energy_excess(tr["energy"]["storage_J"], tr["contact"]["env_energy_J"])


# -- the running-minimum pass ---------------------------------------------------

def test_max_generation_finds_a_rise_that_the_excess_from_t0_hides():
    # 1 J dissipated early (a margin), then 0.4 J generated: the excess from
    # t = 0 never exceeds 0, the rise over [2, 4] is 0.4 J
    ex = np.array([0.0, -0.5, -1.0, -0.8, -0.6, -0.7, -1.2, -1.1])
    assert ex.max() == 0.0
    g, i0, i1 = max_generation(ex)
    assert g == pytest.approx(0.4) and (i0, i1) == (2, 4)
    # generation above 0.25 J: at t4 (0.4 J since t2) and t5 (0.3 J since t2)
    assert list(active_generation(ex, 0.25)) == [False, False, False, False, True, True, False, False]


def test_max_generation_is_zero_for_a_non_increasing_excess_and_inf_for_a_non_finite_one():
    assert max_generation(np.array([0.0, -1.0, -1.0, -3.0]))[0] == 0.0
    assert max_generation(np.array([0.0, np.nan, 1.0]))[0] == math.inf


def test_max_generation_equals_the_brute_force_maximum_over_all_intervals():
    rng = np.random.default_rng(3)
    ex = np.cumsum(rng.standard_normal(300))
    brute = max(ex[j] - ex[i] for i in range(ex.size) for j in range(i, ex.size))
    assert max_generation(ex)[0] == pytest.approx(brute, abs=1e-12)


# -- the tolerance is fixed: never from the flight's output -------------------

def test_exact_state_tolerance_is_1_mJ_and_the_noisy_one_depends_on_config_and_mission_only():
    cfg, sc = load_config(), load_scenario("paper-sim")
    assert passivity_tolerance_J(cfg, sc) == PASSIVE_TOL_J == 1e-3
    noisy = load_config(sets=["sensor.enabled=true", "controller.rate_hz=100"])
    tol = passivity_tolerance_J(noisy, sc)
    # by hand: sigma_book 0.88 mm (translation), 0.88 mrad x 0.35 m (attitude at the tool),
    # F_ref = 15 N (the sinusoid's peak) + 1 N, 5 sigma at each end
    s = math.hypot(booking_error_std(0.002, 0.004, 0.05, 100.0, 0.3), 0.35 * booking_error_std(0.002, 0.004, 0.05, 100.0, 0.3))
    assert s == pytest.approx(0.934e-3, rel=0.01)
    assert tol == pytest.approx(1e-3 + 10 * 16.0 * s, rel=1e-9)
    # twice the force asked of the mission, (about) twice the allowance; the flight itself plays no part
    sc2 = load_scenario("paper-sim", ["scenario.phases.sinusoid.force_N=25", "scenario.phases.sinusoid.force_amp_N=6"])
    assert passivity_tolerance_J(noisy, sc2) - 1e-3 == pytest.approx((tol - 1e-3) * 32.0 / 16.0, rel=1e-9)


def test_booking_error_std_matches_a_simulation_of_the_booking_filter():
    # the controller's booking (trapezoid of the rate, pulled to the pose with
    # kc = Ts / tc) driven by the sensor's Gauss-Markov errors, alone
    rng = np.random.default_rng(0)
    Ts, tau, sp, sv, tc = 0.01, 0.05, 0.002, 0.004, 0.3
    a, b, kc = math.exp(-Ts / tau), math.sqrt(1 - math.exp(-2 * Ts / tau)), Ts / tc
    n = 400_000
    w = rng.standard_normal((n, 2))
    npos = np.zeros(n)
    nvel = np.zeros(n)
    for k in range(1, n):
        npos[k] = a * npos[k - 1] + b * sp * w[k, 0]
        nvel[k] = a * nvel[k - 1] + b * sv * w[k, 1]
    # a vehicle at rest: the true displacement is 0, so the error is what was booked
    drift, booked, err = 0.0, 0.0, np.zeros(n)
    for k in range(1, n):
        dtw = 0.5 * Ts * (nvel[k - 1] + nvel[k])
        r = drift + (npos[k] - npos[k - 1]) - dtw
        drift = r - kc * r
        booked += dtw + kc * r
        err[k] = booked
    assert np.std(err[1000:]) == pytest.approx(booking_error_std(sp, sv, tau, 1 / Ts, tc), rel=0.05)


# -- every label agrees with every figure beside it ----------------------------

@pytest.mark.parametrize("scenario, sets", [
    ("paper-experiment", []), ("paper-experiment", ["sim.seed=2"]),
    ("paper-sim", ["tank.enabled=false"]), ("contact-10s", []),
])
def test_the_passive_label_agrees_with_the_generation_and_its_tolerance(scenario, sets):
    r = fly(scenario, sets)
    pa = r.summary["passivity"]
    passive = pa["max_generation_J"] <= pa["tolerance_J"]
    assert pa["passive"] == passive
    assert (pa["active_generation_s"] == 0.0) == passive       # no PASSIVE beside seconds of generation
    line = next(ln for ln in format_table(r.summary).splitlines() if ln.startswith("passivity"))
    assert line.endswith("PASSIVE" if passive else "ACTIVE")
    assert pa["max_generation_J"] == pytest.approx(max_generation(excess_of(r))[0], abs=0.0)


def test_paper_experiment_with_noise_is_passive_within_its_fixed_bound_for_several_seeds():
    for seed in range(3):
        pa = fly("paper-experiment", [f"sim.seed={seed}"]).summary["passivity"]
        assert pa["passive"], (seed, pa)
        assert pa["tolerance_J"] == pytest.approx(0.085, abs=0.002)
        assert pa["max_generation_J"] < 0.05          # measured 18-25 mJ; 10 mJ is below the booking floor


# -- the noisy-state error does not accumulate ---------------------------------

def test_a_300_s_noisy_flight_has_the_worst_interval_of_its_30_s_pieces():
    """A booking error that accumulated (a random walk) would make the worst
    interval of a 300 s flight a long one, ~sqrt(10) times that of its 30 s
    pieces; a bounded one keeps it short and equal to the worst piece's."""
    long = fly("paper-experiment", ["scenario.duration_s=300"])
    short = fly("paper-experiment")
    ex = excess_of(long)
    g, i0, i1 = max_generation(ex)
    t = long.record.view("t")
    assert g <= long.summary["passivity"]["tolerance_J"] == short.summary["passivity"]["tolerance_J"]
    assert t[i1] - t[i0] < 5.0                                  # a short interval, not a drift
    n30 = int(round(30.0 / (t[1] - t[0])))
    pieces = [max_generation(ex[k:k + n30])[0] for k in range(0, ex.size - n30 + 1, n30 // 2)]
    assert g <= 1.05 * max(pieces)
    assert g < 2.0 * short.summary["passivity"]["max_generation_J"]
