"""The app's state clock (offboard/app/state_clock.py) on synthetic sequences
whose true age is known: a lockstep autopilot (its clock stands still between
steps and runs far faster than the wall), a real-time one (its clock runs on
between states, the answer comes at any phase of the period), transport
jitter, one hiccup, a latency step, and answers that cannot be related."""
import numpy as np
import pytest

from offboard.app.state_clock import StateClock

TS_US = 10_000


def _lockstep(clock, latency_us, n=40, speedup=50.0):
    """State k published at ap time k Ts (sample k Ts - L); the app answers at
    once; the TIMESYNC answer leaves right after the state, tc1 = k Ts."""
    wall = 1_000_000_000
    for k in range(n):
        pub_us = 5_000_000 + k * TS_US
        clock.on_state(pub_us - latency_us, wall + 50_000)
        req = wall + 20_000
        clock.on_timesync(req, req + 60_000, pub_us * 1000)      # 60 us round trip on the wall
        wall += int(TS_US * 1000 / speedup)


def test_a_lockstep_autopilots_state_age_is_measured_exactly():
    c = StateClock(window_s=0.5)
    _lockstep(c, 20_000)
    assert c.age_s == pytest.approx(0.020, abs=1e-4)
    assert c.jitter_s < 1e-4


def _realtime(clock, latency_us, delay_us, rng, n=200, ts_every=5, offset_ns=7_123_456_789):
    """Autopilot clock = wall + offset; state k published at k Ts, arrives after
    delay_us[k]; a TIMESYNC request at a random phase, answered at once."""
    truth = []
    rx_last = None
    for k in range(n):
        pub_ns = 3_000_000_000 + k * TS_US * 1000
        rx = pub_ns + int(delay_us[k] * 1000)
        clock.on_state((pub_ns // 1000) - latency_us, rx - offset_ns)
        rx_last = rx
        truth.append((latency_us + delay_us[k]) * 1e-6)
        if k % ts_every == 0:
            phase = int(rng.uniform(0.1, 0.9) * TS_US * 1000)
            req_wall = rx_last + phase
            one_way = 80_000
            tc1 = req_wall + one_way                       # the autopilot's clock when it answers
            clock.on_timesync(req_wall - offset_ns, req_wall + 2 * one_way - offset_ns, tc1)
    return np.array(truth)


def test_a_real_time_autopilots_state_age_includes_the_transport_and_ignores_the_answer_phase():
    rng = np.random.default_rng(1)
    c = StateClock(window_s=0.5)
    truth = _realtime(c, 12_000, np.full(200, 300.0), rng)
    assert c.age_s == pytest.approx(truth.mean(), abs=2e-4)      # 12.3 ms


def test_transport_jitter_is_measured_as_the_ages_spread():
    rng = np.random.default_rng(2)
    c = StateClock(window_s=2.0)
    delay = 500.0 + np.abs(rng.normal(0.0, 2000.0, 200))     # ms-scale arrival jitter
    truth = _realtime(c, 5_000, delay, rng, ts_every=1)
    lo, hi = np.percentile(truth[-200:], [16, 84])
    assert c.jitter_s == pytest.approx(0.5 * (hi - lo), rel=0.3)
    assert c.jitter_s > 5e-4


def test_one_scheduling_hiccup_is_no_latency():
    rng = np.random.default_rng(3)
    c = StateClock(window_s=0.5)
    delay = np.full(200, 200.0)
    delay[190] = 40_000.0                                     # one state 40 ms late
    _realtime(c, 5_000, delay, rng, ts_every=1)
    assert c.age_s == pytest.approx(0.0052, abs=3e-4)
    assert c.verdict(0.012, 0.004) == ""


def test_a_latency_step_shows_within_the_window_and_the_verdict_names_the_figures_and_the_key():
    c = StateClock(window_s=0.3)
    _lockstep(c, 4_000, n=40)
    assert c.verdict(0.012, 0.004) == ""
    wall = 2_000_000_000
    for k in range(40, 80):                                  # latency now 30 ms
        pub = 5_000_000 + k * TS_US
        c.on_state(pub - 30_000, wall)
        c.on_timesync(wall, wall + 50_000, pub * 1000)
        wall += 200_000
    assert c.age_s == pytest.approx(0.030, abs=1e-4)
    why = c.verdict(0.012, 0.004)
    assert "30.0 ms old" in why and "12.0 ms" in why and "link.max_state_latency_s" in why and "\n" not in why


def test_jitter_beyond_its_envelope_is_refused_with_its_own_key():
    c = StateClock(window_s=1.0)
    for k, a in enumerate(np.tile([0.002, 0.010], 20)):
        c.on_age(a * 1e6, 1_000_000 + k * TS_US)
    why = c.verdict(0.012, 0.002)
    assert "jitter" in why and "link.max_state_jitter_s" in why


def test_too_few_samples_judge_nothing_and_unrelatable_answers_are_counted_not_used():
    c = StateClock(window_s=0.5)
    assert c.on_timesync(0, 10, 5_000_000) is None              # no state yet
    c.on_state(1_000_000, 10_000_000)
    assert c.on_timesync(20_000_000, 10_000_000, 5_000_000_000) is None   # negative round trip
    assert c.on_timesync(1_000_000, 2_000_000, 5_000_000_000) is None     # answered before the state came
    assert c.rejected == 3 and c.n == 0
    c.on_age(50_000, 1_000_000)
    assert c.verdict(0.012, 0.004) == ""                         # one sample judges nothing
    assert np.isnan(c.jitter_s)


def test_zenoh_stamps_give_the_age_directly():
    c = StateClock(window_s=0.5)
    for k in range(100):
        c.on_age(8_000 + (k % 3) * 100, 1_000_000 + k * 4_000)
    assert c.age_s == pytest.approx(0.0081, abs=1e-4)
    assert c.n == 100                                            # 0.4 s of samples, all in the window


def test_the_figures_are_the_median_and_half_the_16_84_spread_of_the_window_and_follow_each_new_sample():
    """The figures are cached per sample: every new sample must move them, and
    they equal numpy's median / 16-84 % percentiles of the samples in the window."""
    rng = np.random.default_rng(3)
    c = StateClock(window_s=0.5)
    ages = []
    for k in range(200):
        age = 0.01 + 0.004 * rng.standard_normal()
        c.on_age(age * 1e6, 1_000_000 + k * 10_000)       # 10 ms apart: the window holds the last 51
        ages.append(age)
        w = np.array(ages[-51:])
        assert c.age_s == pytest.approx(float(np.median(w)), abs=1e-12)
        if k == 0:
            assert np.isnan(c.jitter_s)                      # one sample has no spread
            continue
        lo, hi = np.percentile(w, [16.0, 84.0])
        assert c.jitter_s == pytest.approx(0.5 * (hi - lo), abs=1e-12)
