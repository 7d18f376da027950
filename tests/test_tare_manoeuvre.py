"""The tare manoeuvre (config mission.tare_excitation_*): what it makes the
true rotors do in free flight, what it costs and what it never does (touch
the wall, generate energy), the one-line refusals of a manoeuvre that does
not fit its phase, and the identification's reading of a common thrust gain
from its yaw -- each judged from the plant's truth."""
import numpy as np
import pytest

from offboard.config import ConfigError, MissionConfig, load_config
from offboard.control.records import REFERENCE
from offboard.mission import Mission, load_flight, load_scenario
from sitl.inproc import fill_references, run_inproc

ON = ("mission.tare_excitation=true",)
OFF = ("mission.tare_excitation=false",)
WINDOW = (5.0, 7.0)            # paper-experiment: the climb's hold, where the manoeuvre flies


def _flight(config=(), plant=()):
    cfg, sc = load_flight(None, list(config) + list(plant), "paper-experiment")
    res = run_inproc(cfg, sc)
    r, n = res.record, res.record.n
    return res, r, r.t[:n]


def _patterns(r, t):
    """Over the window, the true thrust pattern the 8 N push moves (rotors
    3/6 up, 2/5 down: body-x force) and the one a lateral force moves
    (rotors 1/4 against the others), N."""
    w = (t >= WINDOW[0]) & (t < WINDOW[1])
    lam = r.truth["rotors"]["thrust_N"][:len(t)][w]
    fx = (lam[:, 2] + lam[:, 5] - lam[:, 1] - lam[:, 4]) / 2.0
    fy = (lam[:, 0] + lam[:, 3]) - (lam[:, 1] + lam[:, 2] + lam[:, 4] + lam[:, 5]) / 2.0
    return fx, fy


def test_the_tare_manoeuvre_moves_the_true_rotor_thrusts_like_a_push_would_without_touching_or_generating():
    """Off, the climb's hold leaves the true thrusts nearly still (what left
    the identification with little to read); on, the push's pattern and the
    lateral one both swing by newtons; the wall never feels the vehicle
    before the contact phase, every interval stays passive, the tank pays
    for the command-frame moves, and the regulate phase keeps its figure."""
    res_off, r_off, t_off = _flight(OFF)
    res_on, r_on, t_on = _flight(ON)
    (fx_off, fy_off), (fx_on, fy_on) = _patterns(r_off, t_off), _patterns(r_on, t_on)
    # the push's pattern still settles from the climb in both flights (the
    # same up to 5 s: same noise draws); what the manoeuvre adds is their difference
    assert np.std(fx_on - fx_off) > 0.5, np.std(fx_on - fx_off)      # measured 0.70 N
    assert np.std(fy_off) < 0.2 and np.std(fy_on) > 0.6, (np.std(fy_off), np.std(fy_on))   # 0.07 -> 0.87 N
    free = t_on < 12.0
    assert np.max(r_on.truth["contact"]["normal_force_N"][:len(t_on)][free]) == 0.0
    s_on, s_off = res_on.summary, res_off.summary
    assert s_on["passivity"]["max_generation_J"] <= s_on["passivity"].get("tolerance_J", 0.085)
    assert s_on["tank"]["min_J"] < s_off["tank"]["min_J"]      # the moves are booked: the tank pays
    rms = lambda s: next(p["force_rms_error_N"] for p in s["phases"] if p["name"] == "regulate")
    assert rms(s_on) == pytest.approx(rms(s_off), abs=0.03)


def test_the_manoeuvre_ends_where_it_started_and_is_filled_block_wise_exactly():
    """C returns to the phase's pose (whole periods), and the in-process
    loop's block-filled references equal the mission's, period by period,
    with every axis of the manoeuvre flying."""
    sc = load_scenario("paper-experiment")
    m = MissionConfig(tare_excitation=True, tare_excitation_amplitude_m=[0.03, 0.0, 0.02],
                      tare_excitation_amplitude_deg=[0.0, 0.0, 10.0], tare_excitation_frequency_hz=2.0,
                      tare_excitation_cycles=1.0)
    mis = Mission(sc, m)
    Ts = 0.01
    n = int(round(sc.duration_s / Ts))
    slow = np.zeros(n, REFERENCE)
    for k in range(n):
        mis.reference(k * Ts, slow[k])
    fast = np.zeros(n, REFERENCE)
    fill_references(Mission(sc, m), Ts, n, fast, np.zeros(n, np.int64))
    assert fast.tobytes() == slow.tobytes()
    t = np.arange(n) * Ts
    flying = (t > 5.0) & (t < 6.5)                              # x, z, yaw: 0.5 s each from 5 s
    off_pose = np.abs(slow["command_position"][flying] - sc.phases[1].command_position_m).max(axis=0)
    assert np.all(off_pose > 0.015), off_pose                   # yaw about the centre moves C along y
    assert np.abs(slow["command_rotation"][flying] - np.eye(3)).max() > 0.1
    after = (t >= 6.5) & (t < 7.0)                              # back at rest at the phase's pose
    assert np.allclose(slow["command_position"][after], sc.phases[1].command_position_m, atol=1e-12)
    assert np.allclose(slow["command_rotation"][after], np.eye(3), atol=1e-12)


@pytest.mark.parametrize("sets, words", [
    (["mission.tare_excitation_cycles=5"], "does not end before 7.00 s"),
    (["scenario.phases.contact.excite=true"], "needs a free tool"),
    (["mission.tare_excitation_cycles=1.5"], "whole number"),
    (["mission.tare_excitation_frequency_hz=10"], "must be in [0.1, 3]"),
])
def test_a_manoeuvre_that_does_not_fit_is_refused_in_one_line_before_the_flight(sets, words):
    with pytest.raises(ConfigError) as e:
        load_flight(None, list(ON) + sets, "paper-experiment")
    assert words in str(e.value) and "\n" not in str(e.value)


YAW = ("mission.tare_excitation=true", "mission.tare_excitation_amplitude_m=[0, 0, 0]",
       "mission.tare_excitation_amplitude_deg=[0, 0, 15]", "mission.tare_excitation_frequency_hz=2",
       "mission.tare_excitation_cycles=2", "sensor.enabled=false")
STRONG = ("scenario.plant.rotor_thrust_factors=[1.07, 1.07, 1.07, 1.07, 1.07, 1.07]",)


def _scales_after_solve(config):
    res, r, t = _flight(config, STRONG)
    s = r.out["rotors"]["thrust_scale"][np.searchsorted(t, 12.5)]       # right after the free-flight solve
    late = t > 28.0
    f_err = float(np.mean(r.truth["contact"]["normal_force_N"][:len(t)][late] - r.ref["force_cmd_N"][:len(t)][late]))
    return s, f_err


def test_the_yaw_of_the_manoeuvre_reads_a_common_thrust_gain_that_the_median_prior_cannot():
    """Every rotor 7 % stronger than its curve: to the force data that is a
    7 % lighter vehicle, so the median prior keeps the scales at 1 and the
    push overshoots; the yaw torques (the inertia as the reference) read the
    gain.  Judged from the plant's thrust factors and the wall's force."""
    s_yaw, f_yaw = _scales_after_solve(YAW + ("controller.thrust_scale_common_from_yaw=true",))
    s_med, f_med = _scales_after_solve(YAW)
    assert np.all(np.abs(s_yaw - 1.07) <= 0.01), s_yaw                 # measured 1.068-1.073
    assert np.all(np.abs(s_med - 1.0) <= 0.01), s_med
    assert abs(f_yaw) < f_med - 0.25, (f_yaw, f_med)
