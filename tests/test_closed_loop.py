"""The paper's claims, closed in-process: force tracking into a wall, the
tank's bounds in discrete time, passivity with the tank and its loss without."""
import dataclasses

import numpy as np
import pytest

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from flight_logs.summary import contact_events, energy_excess


def fly(sets=(), scenario="paper-sim"):
    cfg = load_config(sets=[s for s in sets if not s.startswith("scenario.")])
    sc = load_scenario(scenario, [s for s in sets if s.startswith("scenario.")])
    return run_inproc(cfg, sc)


def test_a_10_N_command_into_the_wall_gives_10_N_of_true_contact_force():
    r = fly(["scenario.duration_s=12"])
    t, fn = r.record.view("t"), r.record.view("truth")["contact"]["normal_force_N"]
    late = (t > 10.0) & (t < 12.0)
    assert abs(fn[late].mean() - 10.0) < 0.1
    assert np.abs(fn[late] - 10.0).max() < 0.1


def test_without_tracking_the_impedance_alone_only_preloads_the_wall():
    r = fly(["scenario.duration_s=6"])
    fn = r.record.view("truth")["contact"]["normal_force_N"]
    assert 0.3 < fn[-1] < 1.5      # K_t x 5 cm behind the surface = 0.75 N


@pytest.mark.parametrize("rate", [100, 250])
def test_with_the_tank_paper_sim_is_passive_at_100_and_250_Hz(rate):
    r = fly([f"controller.rate_hz={rate}"])
    assert r.summary["passivity"]["max_generation_J"] <= 1e-3      # over any interval
    assert r.summary["passivity"]["active_generation_s"] == 0.0


def test_the_corner_of_the_accepted_envelope_is_passive():
    """The config accepts controller.rate_hz >= 100 and tank.eta1 <= 0.85:
    the slowest rate with the largest damper credit is still passive on every
    interval (the plant's energies are the referee)."""
    r = fly(["controller.rate_hz=100", "tank.eta1=0.85"])
    assert r.summary["passivity"]["max_generation_J"] <= 1e-3
    assert r.summary["passivity"]["active_generation_s"] == 0.0


def test_a_damper_credit_beyond_the_envelope_is_not_passive():
    """Why the config stops eta1 at 0.85: the rotors' lag makes the booked
    damper dissipation larger than the real one, so crediting nearly all of it
    lets the tank generate energy (the plant's energies show it)."""
    cfg = load_config()
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, rate_hz=100.0),
                              tank=dataclasses.replace(cfg.tank, eta1=0.95))   # past validation on purpose
    r = run_inproc(cfg, load_scenario("paper-sim"))
    assert r.summary["passivity"]["max_generation_J"] > 1e-3


def test_without_the_tank_active_generation_appears_in_the_sinusoid_phase():
    r = fly(["tank.enabled=false"])
    assert r.summary["passivity"]["max_generation_J"] > 0.1
    assert not r.summary["passivity"]["passive"]
    t = r.record.view("t")
    tr = r.record.view("truth")
    ex = energy_excess(tr["energy"]["storage_J"], tr["contact"]["env_energy_J"])
    sin = t >= 14.0
    assert ex[sin].max() - ex[sin][0] > 0.1   # energy generated while tracking the sinusoid


def test_paper_topology_is_passive_too_but_moves_much_more_energy_through_the_tank():
    wo = fly([])
    pa = fly(['tank.topology="paper"'])
    assert pa.summary["passivity"]["max_generation_J"] <= 1e-3
    swing = lambda r: r.summary["tank"]["max_J"] - r.summary["tank"]["min_J"]  # noqa: E731
    assert swing(pa) > 5 * swing(wo)


# (scenario, sets, contact events from truth: made, lost, regained)
HOSTILE = {
    "20 N into a very soft wall": ("paper-sim", ["scenario.walls.0.stiffness_N_m=100", "scenario.phases.regulate.force_N=20",
                                                 "scenario.phases.sinusoid.force_N=20"], (True, False, False)),
    "a wall that recedes under the push": ("tank-receding-wall", [], (True, False, False)),
    "contact lost mid-regulation": ("paper-sim", ["scenario.walls.0.t_off_s=10.0"], (True, True, False)),
    "contact lost and regained": ("tank-contact-loss", ["scenario.config.tracking.contact_supervisor=true"], (True, True, True)),
    "contact lost and regained, no supervisor": ("tank-contact-loss", [], (True, True, True)),
}


@pytest.mark.parametrize("topology", ["wrench-only", "paper"])
@pytest.mark.parametrize("case", list(HOSTILE))
def test_tank_stays_within_its_bounds_in_discrete_time_in_hostile_scenarios(case, topology):
    scenario, sets, events = HOSTILE[case]
    sets = sets + [f'tank.topology="{topology}"', "scenario.config.tank.initial_J=20", "scenario.config.tank.min_J=5",
                   "scenario.config.tank.max_J=40", "scenario.config.tank.hysteresis_J=0.5"]
    r = fly(sets, scenario)
    # the hostile thing really happened (truth): touched, lost, regained
    assert contact_events(r.record.view("t"), r.record.view("truth")["contact"]["normal_force_N"]) == events
    E = r.record.view("out")["tank"]["energy_J"]
    assert E.min() >= 5.0 - 1e-9 and E.max() <= 40.0 + 1e-9
    # saturation may leave energy the tank could not pay (reported, never hidden);
    # the flight stays passive by the plant's truth, over every interval
    assert r.summary["passivity"]["max_generation_J"] <= 1e-3


def test_paper_experiment_tracks_the_force_steps_with_a_noisy_100_Hz_state():
    r = fly([], scenario="paper-experiment")
    reg = [p for p in r.summary["phases"] if p["name"] == "regulate"][0]
    assert reg["force_rms_error_N"] <= 0.3
    assert r.summary["tank"]["min_J"] >= 5.0


def test_an_almost_empty_tank_cuts_the_tracking_port_and_pays_for_nothing_it_cannot():
    # 20 N into a soft wall needs more than the 0.5 J left above E^-: the gate
    # must close the port (alpha = 0) rather than let the tank pay past E^-
    scenario, sets, _ = HOSTILE["20 N into a very soft wall"]
    r = fly(sets + ["tank.initial_J=5.5", "tank.max_J=40"], scenario)
    tank = r.record.view("out")["tank"]
    assert tank["energy_J"].min() >= 5.0 and tank["unbooked_J"].max() == 0.0
    assert r.summary["passivity"]["max_generation_J"] <= 1e-3
    assert np.count_nonzero(tank["alpha"] < 0.5) > 250          # cut for more than a second
