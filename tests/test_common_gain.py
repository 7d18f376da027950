"""The rotors' common thrust gain: what free flight can tell of it and what
it cannot.  Translation shows only gain/mass (m a = s F - m g) and rotation
only gain/inertia (J alpha = s tau), so the gain needs one of them known:
the inertia-referenced identification (controller.thrust_scale_common_from_inertia)
reads it when the model's inertia is right, and nothing reads it when mass
and inertia are both off -- which the sweep labels.  Judged from the plant's
thrust factors, its true trajectory and the wall's force."""
import numpy as np
import pytest

from offboard.config import load_config
from offboard.flight import true_vehicle
from offboard.mission import effective_config, load_flight
from sitl.inproc import run_inproc
from sitl.sweep.cases import make_cases
from sitl.sweep.spec import load_spec
from sitl.physics.vehicle import rotor_factors
from sitl.sweep.statics import common_gain_reason, common_gain_statics

YAW = ("mission.tare_excitation_amplitude_deg=[0, 0, 15]", "mission.tare_excitation_frequency_hz=2")
INERTIA = ("controller.thrust_scale_common_from_inertia=true",)
K = 1.07
STRONG = (f"scenario.plant.rotor_thrust_factors=[{K}, {K}, {K}, {K}, {K}, {K}]",)
HEAVY_COM = ("scenario.plant.mass_kg=1.84", "scenario.plant.com_offset_m=[0, 0.02, 0]")
SCALED = (f"scenario.plant.mass_kg={1.6 * K}", f"scenario.plant.inertia_kg_m2=[{0.02 * K}, {0.02 * K}, {0.04 * K}]") + STRONG


def _fly(sets):
    cfg, sc = load_flight(None, list(sets), "paper-experiment")
    res = run_inproc(cfg, sc)
    r, n = res.record, res.record.n
    t = r.t[:n]
    s = np.asarray(r.out["rotors"]["thrust_scale"][np.searchsorted(t, 12.5)], float)   # right after the solve
    late = t > 28.0
    f_err = float(np.mean(r.truth["contact"]["normal_force_N"][:n][late] - r.ref["force_cmd_N"][:n][late]))
    return res, s, f_err, t, r.truth["state"]["position"][:n], (cfg, sc)


def test_a_common_thrust_gain_on_a_heavier_vehicle_with_its_com_off_is_read_against_the_inertia_and_the_push_lands():
    """Every rotor 7 % over its curve on a 15 % heavier vehicle with its CoM
    2 cm off: the median prior reads the scales at ~1 and the wall gets
    ~+0.8 N too much at 8 N; with the mass and the CoM in the fit the yaw
    reads the gain (measured 1.061-1.081, mean 1.073) and the push lands
    within ~0.15 N, passive."""
    res_i, s_i, f_i, *_ = _fly(YAW + INERTIA + STRONG + HEAVY_COM)
    res_m, s_m, f_m, *_ = _fly(YAW + STRONG + HEAVY_COM)
    assert abs(float(np.mean(s_i)) - K) <= 0.01 and np.all(np.abs(s_i - K) <= 0.025), s_i
    assert abs(float(np.mean(s_m)) - 1.0) <= 0.02, s_m                        # the prior: the gain unread
    assert f_m > 0.5, f_m                                                     # measured +0.77 N
    assert abs(f_i) < 0.25, f_i                                               # measured +0.14 N
    pa = res_i.summary["passivity"]
    assert pa["max_generation_J"] <= pa["tolerance_J"]


def test_a_vehicle_scaled_alike_in_mass_inertia_and_rotor_gain_flies_free_as_the_model_so_no_free_flight_reads_its_gain():
    """Mass, inertia and every rotor's gain all 7 % over the model: the free
    phases (climb, tare manoeuvre with its yaw, approach) fly the same true
    path as the model vehicle to within micrometres -- the fused state, all
    the controller sees, cannot differ -- so the inertia-referenced fit reads
    the same scales (1.000) for both and the scaled vehicle pushes ~7 %
    too hard.  The sweep's label predicts that error from the truth."""
    res_a, s_a, f_a, t_a, p_a, _ = _fly(YAW + INERTIA + ("sensor.enabled=false",))
    res_b, s_b, f_b, t_b, p_b, (cfg_b, sc_b) = _fly(YAW + INERTIA + ("sensor.enabled=false",) + SCALED)
    free = t_a < 11.0
    assert np.ptp(p_a[free], axis=0).max() > 0.5                              # it did fly (1.08 m)
    assert np.abs(p_a[free] - p_b[free]).max() < 1e-3                         # measured 5e-5 m (the feet's lift-off)
    assert np.allclose(s_a, s_b, atol=1e-3) and np.allclose(s_b, 1.0, atol=2e-3), (s_a, s_b)
    assert abs(f_a) < 0.1, f_a
    cg = common_gain_statics(effective_config(cfg_b, sc_b), sc_b)
    assert cg["observable"] is False and cg["gain"] == pytest.approx(K)
    assert cg["push_error_N"] == pytest.approx((K - 1.0) * 8.0)
    assert f_b == pytest.approx(cg["push_error_N"], abs=0.15), (f_b, cg)      # measured +0.56 N


def test_the_sweep_labels_the_common_gain_of_each_run_from_the_true_vehicle():
    """Fault matrix (mass off, inertia the model's): observable against the
    inertia, its gain the median of the true factors; robustness (mass and
    inertia both off): unobservable; each reason one line."""
    fm = make_cases(load_spec("fault-matrix"))[0]
    rb = next(c for c in make_cases(load_spec("robustness"))
              if abs(c.values["mass_error"]) > 0.02 and abs(c.values["inertia_error"]) > 0.02)
    base = load_config()
    cg_fm, cg_rb = (common_gain_statics(effective_config(base, c.scenario), c.scenario) for c in (fm, rb))
    k_true = rotor_factors(true_vehicle(effective_config(base, fm.scenario), fm.scenario))
    assert cg_fm["gain"] == pytest.approx(float(np.median(k_true)))
    assert cg_fm["observable"] is True and cg_fm["mass_ratio"] == pytest.approx(1.0 + fm.values["mass_error"])
    assert cg_rb["observable"] is False
    assert cg_rb["inertia_ratio"] == pytest.approx(1.0 + rb.values["inertia_error"], rel=1e-6)
    r_fm, r_rb = common_gain_reason(cg_fm), common_gain_reason(cg_rb)
    assert "observable against the inertia" in r_fm and "unobservable by free flight" in r_rb
    assert "\n" not in r_fm + r_rb


def test_without_a_yaw_in_the_manoeuvre_the_inertia_referenced_fit_keeps_the_median_prior_flight_for_flight():
    """The common level needs the yaw: with the default manoeuvre (no yaw)
    the joint fit has nothing to read it from, so the flight with it on is
    the flight with it off, byte for byte (scales, wrenches, tank, truth)."""
    faults = ("scenario.plant.weak_rotor=4", "scenario.plant.mass_kg=1.84") + STRONG
    cfg_on, sc_on = load_flight(None, list(INERTIA + faults), "paper-experiment")
    cfg_off, sc_off = load_flight(None, list(faults), "paper-experiment")
    a, b = run_inproc(cfg_on, sc_on).record, run_inproc(cfg_off, sc_off).record
    assert a.n == b.n
    assert a.out[:a.n].tobytes() == b.out[:b.n].tobytes()
    assert a.truth[:a.n].tobytes() == b.truth[:b.n].tobytes()
