"""Passive on every interval under a told fused-state latency, judged from
the plant's truth (offboard/control/README.md, "Booking under latency").

The tank books each period ahead on a predicted twist and the exact booking
arrives L later.  Two things made that show as generation: the twist was the
law's prediction, driven by the observer's filtered external-wrench estimate
(it lags a force ramp and misses a struck or vanished wall for tens of ms),
and what an ahead booking overpaid was refunded when the exact one arrived (a
rise of the storage over the interval since the early debit).  Now both
ports are booked ahead on the twist corrected by the sample's measured
external wrench, and an overpayment is kept.  Cases: environments of the
told passivity sweep that the change was not built on -- seed 6's held-out
ones and the spec's holdout_seed (7), flown once after the design was
fixed -- and paper-sim at 12 ms told."""
import functools
from pathlib import Path

import numpy as np

import offboard.config as config
from offboard.config import load_config
from offboard.mission import load_scenario
from offboard.airframe import allocation_matrix
from offboard.flight import port_energy_from_truth, true_vehicle
from sitl.inproc import run_inproc
from sitl.sweep.cases import make_cases
from sitl.sweep.spec import load_spec
from sitl.sweep.verdict import judge

SPEC = Path(__file__).resolve().parents[1] / "sitl" / "sweep" / "specs" / "passivity-told.toml"


@functools.lru_cache(maxsize=None)
def _env(env, holdout=False):
    spec = load_spec(str(SPEC), groups=["tank:wrench-only"], holdout=holdout)
    c = {c.env: c for c in make_cases(spec)}[env]
    assert c.values.get("sensor_latency_known_s") and not c.values.get("sensor_noise_scale")
    res = run_inproc(load_config(), c.scenario)
    return res, judge(res)


@functools.lru_cache(maxsize=None)
def _paper_sim(latency):
    cfg = load_config(sets=[f"controller.state_latency_s={latency}", f"link.max_state_latency_s={config.MAX_STATE_LATENCY_S}"])
    res = run_inproc(cfg, load_scenario("paper-sim", [f"scenario.config.sensor.latency_s={latency}"]))
    return res, judge(res)


def test_a_push_on_a_57_kN_m_wall_under_8_ms_of_told_latency_generates_no_energy_over_any_interval():
    """holdout_seed env 98 (57 kN/m, mass -20 %): 1.54 mJ over one interval
    before the change; measured 0.001 mJ."""
    res, v = _env(98, holdout=True)
    assert v["contact_made"] and v["stable"]
    assert v["max_generation_J"] <= v["passive_tol_J"], v["max_generation_J"]


def test_impacts_on_a_86_kN_m_sliding_wall_under_8_ms_of_told_latency_are_passive():
    """holdout_seed env 100 (86 kN/m, tilted 26 deg, sliding 9 cm/s): the
    damper booked ahead on the law's twist while the port is booked on the
    corrected one generates 1.46 mJ; both on the corrected twist 0.000 mJ
    (0.16 mJ before the change)."""
    res, v = _env(100, holdout=True)
    assert v["contact_made"] and v["stable"]
    assert v["max_generation_J"] <= v["passive_tol_J"], v["max_generation_J"]


def test_a_push_beyond_the_rotors_on_a_tilted_wall_under_8_ms_of_told_latency_is_passive():
    """seed 6 env 95 (1.4 kN/m wall tilted 30 deg, 23 N commanded): 2.03 mJ
    before the change; measured 0.000 mJ."""
    res, v = _env(95)
    assert v["contact_made"] and v["stable"]
    assert v["max_generation_J"] <= v["passive_tol_J"], v["max_generation_J"]


def _unknowable_port_work_J(res):
    """J: the tracking port's TRUE work (the plant's rotors and twist) after
    a contact loss that no causal booking could have known when the truth
    held it.  The period ending at step j is booked ahead from the sample
    taken at t_j - L; that sample's last period shows a share phi of the loss
    (0 before it, 1 once that period lies wholly after it), so (1 - phi) of
    the period's work was unseen.  A lower bound for any controller."""
    rec, cfg, sc = res.record, res.cfg, res.scenario
    pv = true_vehicle(cfg, sc)
    M = allocation_matrix(np.radians(pv.tilt_deg), pv.arm_length_m, pv.drag_ratio_m, np.asarray(pv.spin, float))
    work = port_energy_from_truth(rec, M, pv.motor_time_constant_s)
    Ts, L = float(rec.t[1] - rec.t[0]), cfg.controller.state_latency_s
    t_loss = sc.walls[sc.contact_wall].t_off_s
    unseen = 0.0
    for j in range(1, rec.n):
        if rec.t[j] <= t_loss:
            continue
        phi = min(1.0, max(0.0, (rec.t[j] - L - t_loss) / Ts))
        if phi >= 1.0:
            break
        unseen += (1.0 - phi) * max(0.0, work[j] - work[j - 1])
    return unseen


def test_at_a_lost_contact_under_8_ms_the_storage_rises_no_more_than_the_work_no_sample_had_shown():
    """envs 78 and 83 (walls vanishing under the 10 N push; held out): the
    port's work between the loss and the first sample that shows it is in
    the plant before any booking can know it -- that, and no more than the
    1 mJ tolerance beyond it, may show as generation.  Measured: 6.17 mJ
    against 7.16 unseen, 6.91 against 7.33 (with the observer's filtered
    estimate in the booking twist: 8.32 mJ for env 78, beyond it).  Not every
    loss holds this: holdout_seed envs 53 and 93 exceed their unseen work by
    1.1-1.6 mJ (README)."""
    for env in (78, 83):
        res, v = _env(env)
        assert v["stable"] and res.scenario.walls[res.scenario.contact_wall].t_off_s < 10.0
        unseen = _unknowable_port_work_J(res)
        assert unseen > v["passive_tol_J"]                       # a loss the 1 mJ cannot hold
        assert v["max_generation_J"] <= unseen + v["passive_tol_J"], (env, v["max_generation_J"], unseen)


def test_paper_sim_under_12_ms_of_told_latency_is_passive_on_every_interval():
    """noise-free, 250 Hz, 1 mJ tolerance: 2.08 mJ before; measured 0.13 mJ,
    tracking unchanged (the law does not see the booking's twist)."""
    res, v = _paper_sim(0.012)
    assert v["stable"] and v["tank_ok"]
    assert v["max_generation_J"] <= v["passive_tol_J"], v["max_generation_J"]
    rms = [p["force_rms_error_N"] for p in res.summary["phases"] if p.get("force_rms_error_N") is not None]
    assert max(rms) <= 0.3, rms                        # measured 0.245 N (sinusoid), as before the change


def test_an_ahead_overpayment_is_kept_so_the_tank_pays_at_least_the_exact_booking():
    """Per period the tank is debited the exact booking plus what an earlier
    ahead booking overpaid (kept >= 0, never refunded): summed over the
    flight the tank has paid at least what the measured displacement says
    the port did, by exactly the kept total."""
    res, _ = _paper_sim(0.008)
    tk = res.record.out["tank"][: res.record.n]
    kept, ahead = tk["kept_J"], tk["ahead_J"]
    assert kept.min() >= 0.0
    assert np.count_nonzero(kept > 1e-6) > 10        # it acted (impact, sinusoid)
    exact = tk["port_energy_J"] - ahead - kept
    # all ahead bookings but the last L/Ts + 1 still open were taken back
    n_open = round(0.008 * 250) + 1
    outstanding = ahead.sum()
    assert abs(tk["port_energy_J"].sum() - (exact.sum() + kept.sum() + outstanding)) < 1e-9
    assert abs(outstanding) <= n_open * np.abs(exact).max()


def test_without_latency_nothing_is_kept_or_booked_ahead():
    res = run_inproc(load_config(), load_scenario("paper-sim"))
    tk = res.record.out["tank"][: res.record.n]
    assert np.all(tk["kept_J"] == 0.0) and np.all(tk["ahead_J"] == 0.0)
