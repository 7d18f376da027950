"""Issue 13's target matrix (`hexa sweep fault-matrix`) and the physical
envelope it runs into, judged from the plant's truth and the airframe's
geometry -- never from the controller's own estimate."""
import numpy as np
import pytest

from offboard.airframe import Airframe
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.sweep.cases import make_cases
from sitl.sweep.spec import load_spec


def _plant(case, key):
    pre = f"scenario.plant.{key}="
    return next(o[len(pre):] for o in case.overrides if o.startswith(pre))


def test_the_fault_matrix_flies_every_target_combination_and_the_holdout_other_spreads():
    tune = make_cases(load_spec("fault-matrix"))
    hold = make_cases(load_spec("fault-matrix", holdout=True))
    assert len(tune) == len(hold) == 6 * 2 * 4 * 3
    combos = {(c.values["scenario.plant.weak_rotor"], c.values["mass_error"],
               tuple(c.values["scenario.plant.com_offset_m"]), c.values["rotor_spread_draw"]) for c in tune}
    assert len(combos) == len(tune)
    for c in tune + hold:
        assert "scenario.plant.weak_rotor_factor=0.8" in c.overrides
        assert "scenario.plant.battery_sag_per_min=0.1875" in c.overrides      # 10 % by the end of the 32 s
        k = np.array(eval(_plant(c, "rotor_thrust_factors")))
        assert k.shape == (6,) and np.all(np.abs(k - 1.0) <= 0.1)
        assert np.linalg.norm(c.values["scenario.plant.com_offset_m"]) == pytest.approx(0.02)
        assert float(_plant(c, "mass_kg")) in (pytest.approx(1.36), pytest.approx(1.84))
    spreads = lambda cs: {_plant(c, "rotor_thrust_factors") for c in cs}
    assert len(spreads(tune)) == 3 and not spreads(tune) & spreads(hold)     # held-out spreads never tuned on


def _static_rotor_thrusts(mass_kg, com_m, push_N, R=np.eye(3)):
    """True rotor thrusts that hold the vehicle still at attitude R (body ->
    NED; level by default) against the wall (normal: NED +x) with push_N at
    the tool tip (the allocation matrix is square: the answer is unique,
    whatever the controller does)."""
    cfg = load_config()
    v, c = cfg.vehicle, cfg.controller
    a = Airframe.from_params(v.tilt_deg, v.arm_length_m, v.drag_ratio_m, v.spin, v.rotor_max_thrust_N,
                             v.thrust_curve_k, c.allocation_weights, v.rotor_min_thrust_N)
    fg = R.T @ np.array([0.0, 0.0, mass_kg * v.gravity_m_s2])
    fc = R.T @ np.array([-push_N, 0.0, 0.0])
    tau = np.cross(com_m, fg) + np.cross(np.asarray(v.tool_offset_m, float), fc)
    return np.linalg.solve(a.M, -np.r_[tau, fg + fc])


@pytest.mark.parametrize("com", [[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, -0.02, 0.0]])
def test_a_15_percent_lighter_vehicle_with_its_com_2cm_off_cannot_push_8_N_level(com):
    """Outside the physics, not the controller: one of the rotors unloaded
    by the push (2 or 5) would need negative thrust; 15 % heavier it is fine."""
    assert _static_rotor_thrusts(1.36, np.array(com), 8.0).min() < -0.05
    assert _static_rotor_thrusts(1.84, np.array(com), 8.0).min() > 0.5


def _lighter_flight(config=()):
    """Mass -15 %, CoM 2 cm right: the push at 8 N is infeasible level."""
    from offboard.geometry import quat_to_rot
    from sitl.sweep.verdict import judge
    res = run_inproc(load_config(sets=list(config)), load_scenario("paper-experiment", [
        "scenario.plant.mass_kg=1.36", "scenario.plant.com_offset_m=[0.0, 0.02, 0.0]"]))
    r, n = res.record, res.record.n
    late = r.t[:n] > 28.0                                  # the 8 N step, settled
    lam = r.truth["rotors"]["thrust_N"][:n][late]
    wall = float(np.mean(r.truth["contact"]["normal_force_N"][:n][late]))
    # the body's true tilt from level (angle between its down axis and NED down)
    q = r.truth["state"]["q"][:n][late]
    tilt = np.degrees([np.arccos(np.clip(quat_to_rot(qi)[2, 2], -1.0, 1.0)) for qi in q])
    return lam, wall, tilt, judge(res)


def test_the_lighter_vehicle_gives_a_few_degrees_of_attitude_and_pushes_the_full_8_N():
    """Truth of a flight in that corner.  Level (the tilt off), the rotor the
    statics say goes negative sits at zero thrust and the wall sees less
    than 8 N.  With the saturation tilt (default) the command frame gives
    attitude instead: the wall gets the full force within 0.2 N, that rotor
    is off its floor, the body tilted at least about what the statics ask
    (1.54 deg; measured 2.65: the tilt grows until the controller's own
    allocation has room) and within the config's bound -- and the flight
    passive on every interval (the tilt is a command-frame move, booked by
    the tank)."""
    from sitl.sweep.statics import contact_statics
    from offboard.mission import effective_config
    assert _static_rotor_thrusts(1.36, np.array([0.0, 0.02, 0.0]), 8.0)[1] < 0.0     # rotor 2
    lam, wall, tilt, v = _lighter_flight(("tracking.saturation_tilt_max_deg=0",))
    assert np.median(lam[:, 1]) < 0.05
    assert wall < 7.8, wall                                                      # measured 7.36 N
    lam, wall, tilt, v = _lighter_flight()
    cfg = load_config()
    sc = load_scenario("paper-experiment", ["scenario.plant.mass_kg=1.36", "scenario.plant.com_offset_m=[0.0, 0.02, 0.0]"])
    need = contact_statics(effective_config(cfg, sc), sc)["tilt_deg"]
    assert wall > 7.8, wall                                                      # measured 7.85 N
    assert np.median(lam[:, 1]) > 0.1, np.median(lam[:, 1])
    assert need - 0.5 < np.median(tilt) < cfg.tracking.saturation_tilt_max_deg + 0.5, (need, np.median(tilt))
    assert v["passive"] and v["stable"] and v["tank_ok"], v


HEAVY_SAG = ("scenario.plant.mass_kg=1.84", "scenario.plant.battery_sag_per_min=0.1875")


def _heavy_flight(config=()):
    res = run_inproc(load_config(sets=list(config)), load_scenario("paper-experiment", list(HEAVY_SAG)))
    r, n = res.record, res.record.n
    t = r.t[:n]
    s = r.out["rotors"]["thrust_scale"][np.searchsorted(t, 12.5)]      # right after the free-flight solve
    late = t > 28.0                                                      # the 8 N step, settled
    f_err = float(np.mean(r.truth["contact"]["normal_force_N"][:n][late] - r.ref["force_cmd_N"][:n][late]))
    return s / np.median(s), f_err


def test_a_heavier_vehicle_s_mass_error_is_not_read_as_a_rotor_pattern_and_its_push_does_not_overshoot():
    """Mass +15 %, rotors as the curve says: to free flight a mass error is
    a common scale on the rotors' force.  With that direction ridged like
    the others the fit put it into rotors 2/5 (0.93) -- the rotors the push
    unloads -- and the wall got 8.3 N for 8.  Judged from the wall's true
    force; the identified pattern against the plant's (all rotors equal)."""
    rel, f_err = _heavy_flight()
    assert np.all(np.abs(rel - 1.0) <= 0.015), rel                  # measured within 0.2 %
    assert abs(f_err) <= 0.2, f_err
    ridged, f_ridged = _heavy_flight(("controller.thrust_scale_identification_common_ridge=1",))
    # the old fit: rotors 1/4 at 1.06 x the median (2, 3, 5, 6 read weak), +0.26 N
    assert np.ptp(ridged) > 0.04 and f_ridged > 0.2, (ridged, f_ridged)


def test_the_sweep_labels_every_push_the_true_vehicle_cannot_hold_level_as_infeasible():
    """The statics the sweep computes per run (true mass, CoM, thrust
    factors, sag, rotor limits) agree with the allocation solved here, and
    on the fault matrix they label the lighter half infeasible (a rotor
    would need negative thrust) and the heavier half feasible."""
    from offboard.mission import effective_config
    from sitl.sweep.statics import contact_statics
    cfg = load_config()
    sc = load_scenario("paper-experiment", ["scenario.plant.mass_kg=1.36", "scenario.plant.com_offset_m=[0.0, 0.02, 0.0]"])
    st = contact_statics(effective_config(cfg, sc), sc)
    assert np.allclose(st["thrust_N"], _static_rotor_thrusts(1.36, np.array([0.0, 0.02, 0.0]), 8.0), atol=1e-9)
    assert st["feasible"] is False and st["worst_rotor"] == 2 and st["worst_thrust_N"] < 0.0
    for c in make_cases(load_spec("fault-matrix")):
        st = contact_statics(effective_config(cfg, c.scenario), c.scenario)
        assert st["feasible"] is (c.values["mass_error"] > 0), (c.id, st)


def _rotation_angle_deg(R):
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


@pytest.mark.parametrize("com", [[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, -0.02, 0.0]])
def test_the_lighter_vehicle_could_push_8_N_tilted_a_few_degrees_and_no_smaller_tilt_would_do(com):
    """The lighter corner is outside the envelope of a LEVEL push only: the
    statics' smallest tilt (a rotation of the body in its own frame, the tip
    a point contact) is a few degrees.  Checked with this file's own
    allocation: at the reported tilt every true rotor is within [0, max];
    at every attitude on a 0.1 deg roll/pitch grid with a smaller tilt (by
    more than the search's resolution) one is not."""
    from offboard.geometry import rot_x, rot_y
    from offboard.mission import effective_config
    from sitl.sweep.statics import contact_statics
    cfg = load_config()
    sc = load_scenario("paper-experiment", ["scenario.plant.mass_kg=1.36", f"scenario.plant.com_offset_m={com}"])
    st = contact_statics(effective_config(cfg, sc), sc)
    assert st["feasible"] is False and 0.3 < st["tilt_deg"] < 3.0, st      # measured 0.62-2.65 deg
    lam_max = cfg.vehicle.rotor_max_thrust_N
    r, p = np.radians(st["tilt_roll_pitch_deg"])
    R = rot_y(p) @ rot_x(r)
    assert _rotation_angle_deg(R) == pytest.approx(st["tilt_deg"], abs=1e-6)
    lam = _static_rotor_thrusts(1.36, np.array(com), 8.0, R)
    assert lam.min() >= -1e-6 and lam.max() <= lam_max, lam
    assert np.allclose(lam, st["tilt_thrust_N"], atol=1e-9)
    g = np.radians(np.arange(-3.0, 3.0001, 0.1))
    for rr in g:
        for pp in g:
            Rg = rot_y(pp) @ rot_x(rr)
            if _rotation_angle_deg(Rg) < st["tilt_deg"] - 0.05:
                lg = _static_rotor_thrusts(1.36, np.array(com), 8.0, Rg)
                assert lg.min() < 0.0 or lg.max() > lam_max, (np.degrees([rr, pp]), lg)
