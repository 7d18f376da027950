"""The tank seen doing its job, closed loop in-process, judged from the
simulator's truth: flights that need more energy than their budget, in both
topologies, with and without the tank (offboard/scenarios/tank-*.toml)."""
import numpy as np
import pytest

from flight_logs.summary import PHYSICAL_TOL_J, contact_events, format_table
from offboard.config import load_config
from offboard.geometry import quat_to_rot
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from offboard.control.records import wrench6
from sitl.world import plant_vehicle, port_energy_from_truth

TOPOLOGIES = ["wrench-only", "paper"]
_cache = {}


def fly(scenario, sets=()):
    key = (scenario, tuple(sets))
    if key not in _cache:
        cfg = load_config(sets=[s for s in sets if not s.startswith("scenario.")])
        sc = load_scenario(scenario, [s for s in sets if s.startswith("scenario.")])
        _cache[key] = run_inproc(cfg, sc)
    return _cache[key]


def topo(t):
    return [f'tank.topology="{t}"']


def tank_out(r, name):
    return r.record.view("out")["tank"][name]


def fn_true(r):
    return r.record.view("truth")["contact"]["normal_force_N"]


def assert_tank_bounds_hold(r):
    """E >= E^- always, never above E^+, nothing unbooked, passive over every
    interval, and the truth's port energy within E_t(0) - E^- + credited."""
    tk = r.cfg.tank
    E = tank_out(r, "energy_J")
    assert E.min() >= tk.min_J - 1e-9 and E.max() <= tk.max_J + 1e-9
    assert tank_out(r, "unbooked_J")[-1] == 0.0
    pa, ph = r.summary["passivity"], r.summary["physical"]
    assert pa["passive"] and pa["max_generation_J"] <= 1e-3, pa
    assert ph["within_budget"] and ph["max_over_budget_J"] <= PHYSICAL_TOL_J, ph


def tool_position(r, k):
    st = r.record.view("truth")["state"]
    R = quat_to_rot(st["q"][k].copy())
    return st["position"][k] + R @ np.asarray(r.cfg.vehicle.tool_offset_m)


# ---------------------------------------------------------------------------
# a surface that gives way under the push

@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_receding_wall_spends_the_budget_then_the_tank_detaches_tracking_and_the_vehicle_settles_at_C(topology):
    # in the paper topology the observer's port is gated by the same small
    # budget and its estimate goes wrong (ERRATA), which trips the contact
    # supervisor first: flown without it there, so that the tank acts
    sets = topo(topology) + ([] if topology == "wrench-only" else ["scenario.config.tracking.contact_supervisor=false"])
    r = fly("tank-receding-wall", sets)
    assert_tank_bounds_hold(r)
    t, alpha = r.record.view("t"), tank_out(r, "alpha")
    tr = r.record.view("truth")
    # the surface really was touched (10 N), followed, and left behind (truth)
    pushing = (t > 9.0) & (t < 10.0)
    if topology == "wrench-only":
        assert abs(fn_true(r)[pushing].mean() - 10.0) < 0.5
    else:
        assert fn_true(r)[pushing].min() > 5.0
    made, lost, regained = contact_events(t, fn_true(r))
    assert made and lost and not regained
    # alpha reaches 0 after the surface started to go, and tracking stops for good
    # (in the paper topology alpha gates the observer's port too, which the
    # 2 J budget cannot carry from the start: ERRATA)
    cut = np.flatnonzero(alpha < 0.5)
    assert cut.size
    if topology == "wrench-only":
        assert t[cut[0]] > 10.0
    late = t > t[-1] - 5.0
    assert np.all(alpha[late] == 0.0) and np.all(r.record.view("out")["wrench"]["tracking"]["force"][:, 0][late] == 0.0)
    assert r.summary["tank"]["budget_exhausted"] and r.summary["tank"]["cut_at_end"]
    # ... and the vehicle settles at its impedance equilibrium: the tool at C, at rest
    C = np.asarray(r.scenario.phases[-1].command_position_m)
    assert np.linalg.norm(tool_position(r, -1) - C) < 0.01
    assert np.linalg.norm(r.record.view("truth")["state"]["velocity"][-1]) < 0.01
    # the tank paid what the port delivered: E0 - E^- = 2 J plus the damping credited
    assert 2.0 < r.summary["physical"]["port_energy_J"] <= r.summary["physical"]["budget_J"] + PHYSICAL_TOL_J


def test_receding_wall_without_the_tank_keeps_pushing_and_delivering_more_the_longer_it_flies():
    r30 = fly("tank-receding-wall", ["tank.enabled=false"])
    r20 = fly("tank-receding-wall", ["tank.enabled=false", "scenario.duration_s=20"])
    t = r30.record.view("t")
    assert abs(fn_true(r30)[t > 28.0].mean() - 10.0) < 0.5          # still pushing at 10 N at the end (truth)
    e30, e20 = r30.summary["physical"]["port_energy_J"], r20.summary["physical"]["port_energy_J"]
    assert e30 > e20 + 3.0                                        # > 0.3 W for 10 s more
    for r in (r20, r30):
        assert not r.summary["physical"]["within_budget"]         # beyond what a tank would have allowed
    assert r30.summary["physical"]["max_over_budget_J"] > r20.summary["physical"]["max_over_budget_J"] + 3.0
    assert not r30.summary["passivity"]["passive"]


# ---------------------------------------------------------------------------
# the surface vanishes under the push; a second one is met further on

@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_contact_loss_with_the_supervisor_off_the_tank_alone_bounds_the_winding_port_and_contact_is_regained(topology):
    r = fly("tank-contact-loss", topo(topology))
    assert not r.cfg.tracking.contact_supervisor
    assert_tank_bounds_hold(r)
    t, tr = r.record.view("t"), r.record.view("truth")
    made, lost, regained = contact_events(t, fn_true(r))
    assert made and lost and regained                             # truth: touched, lost, touched again
    alpha = tank_out(r, "alpha")
    assert np.any(alpha[(t > 10.0) & (t < 12.0)] == 0.0)          # the tank cut the port after the loss
    assert fn_true(r)[-1] > 5.0                                    # pushing on the second surface at the end


def test_contact_loss_without_the_tank_the_winding_port_delivers_beyond_any_budget():
    on, off = fly("tank-contact-loss"), fly("tank-contact-loss", ["tank.enabled=false"])
    t = on.record.view("t")
    k = int(np.searchsorted(t, 10.0))
    after = lambda r: r.summary["physical"]["port_energy_J"] - port_energy_from_truth(  # noqa: E731
        r.record, _M(r), r.cfg.vehicle.motor_time_constant_s)[k]
    assert after(off) > 2.0 * after(on)
    assert not off.summary["physical"]["within_budget"]
    peak = lambda r: float(np.max(fn_true(r)[t > 10.0]))  # noqa: E731
    assert peak(off) > peak(on) + 5.0                             # thrown harder at the second surface


def test_contact_loss_with_the_supervisor_on_needs_no_tank_action_and_regains_contact_too():
    r = fly("tank-contact-loss", ["scenario.config.tracking.contact_supervisor=true"])
    assert r.cfg.tracking.contact_supervisor
    assert_tank_bounds_hold(r)
    assert np.all(tank_out(r, "alpha") == 1.0)
    t, tr = r.record.view("t"), r.record.view("truth")
    assert contact_events(t, fn_true(r)) == (True, True, True)
    assert abs(fn_true(r)[t > 28.0].mean() - 10.0) < 0.5


def _M(r):
    from offboard.airframe import allocation_matrix
    v = plant_vehicle(r.cfg, r.scenario)
    return allocation_matrix(np.radians(v.tilt_deg), v.arm_length_m, v.drag_ratio_m, np.asarray(v.spin, float))


# ---------------------------------------------------------------------------
# a task within its budget, and one beyond it

def test_the_papers_task_completes_within_a_2_J_budget():
    r = fly("tank-budget")
    assert r.cfg.tank.initial_J - r.cfg.tank.min_J == 2.0
    assert_tank_bounds_hold(r)
    assert np.all(tank_out(r, "alpha") == 1.0) and not r.summary["tank"]["budget_exhausted"]
    ph = {p["name"]: p for p in r.summary["phases"]}
    assert ph["regulate"]["force_rms_error_N"] <= 0.05 and ph["sinusoid"]["force_rms_error_N"] <= 0.3
    assert "BUDGET SPENT" not in format_table(r.summary)


def test_the_papers_task_in_the_paper_topology_spends_2_J_on_the_observer_and_says_so():
    # ERRATA: the observer's flows through the tank are large; 2 J is not enough for them
    r = fly("tank-budget", topo("paper"))
    assert_tank_bounds_hold(r)
    cut = r.summary["tank"]["tracking_cut_s"]
    assert r.summary["tank"]["budget_exhausted"] == (cut > 0.0)
    assert ("BUDGET SPENT" in format_table(r.summary)) == (cut > 0.0)


@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_a_task_that_needs_more_than_its_budget_is_cut_visibly(topology):
    r = fly("tank-budget-exceeded", topo(topology))
    assert_tank_bounds_hold(r)
    tk = r.summary["tank"]
    assert tk["budget_exhausted"] and tk["tracking_cut_s"] > 2.0
    text = format_table(r.summary)
    assert "BUDGET SPENT" in text and "tank cut tracking" in text
    sin = next(p for p in r.summary["phases"] if p["name"] == "sinusoid")
    assert sin["force_true_mean_N"] < sin["force_cmd_mean_N"] - 2.0   # it falls short rather than overspend
    off = fly("tank-budget-exceeded", ["tank.enabled=false"])
    assert not off.summary["physical"]["within_budget"]               # the task needed more than 2 J


# ---------------------------------------------------------------------------
# the credit law, from truth: eta of what the damper really dissipated

@pytest.mark.parametrize("eta", [0.5, 0.8])
def test_the_tank_is_credited_eta_of_what_the_damper_truly_dissipated(eta):
    # paper-sim's approach: no tracking, no command-frame move; the tank
    # changes only by the damper's credit and the port's (rotor-lag) residual
    r = fly("paper-sim", [f"tank.eta1={eta}", "scenario.duration_s=6"])
    tr, t = r.record.view("truth"), r.record.view("t")
    Ts = t[1] - t[0]
    st = tr["state"]
    R = np.array([quat_to_rot(q.copy()) for q in st["q"]])
    T = np.concatenate([st["angular_velocity"], np.einsum("nji,nj->ni", R, st["velocity"])], axis=1)
    W_dmp = wrench6(r.record.view("out")["wrench"]["damper"])
    dissipated = -np.sum(W_dmp[:-1] * 0.5 * (T[:-1] + T[1:]), axis=1) * Ts      # truth, J
    port = port_energy_from_truth(r.record, _M(r), r.cfg.vehicle.motor_time_constant_s)
    E = tank_out(r, "energy_J")
    assert dissipated.sum() > 0.5                                                # joules to credit
    gain = E[-1] - E[0] + port[-1]
    assert gain == pytest.approx(eta * dissipated.sum(), abs=2e-3)
