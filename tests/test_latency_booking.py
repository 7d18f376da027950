"""The tank's booking under a predicted fused-state latency, judged from the
plant's truth (offboard/control/README.md, "Latency", booking ahead).

The exact booking runs on the sample's timeline, L late; over those L the
truth already holds what the ports did, so an impact or a lost contact read
as generation over short intervals.  Booking each period ahead on the
predicted twist (taken back when the measured booking arrives) leaves only
the prediction's error over L unbooked.  Cases: environments 29 and 190 of
the passivity sweep with the latency told (tuning cases of the change, the
other latency-only environments held out: README)."""
import functools
from pathlib import Path

import numpy as np

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.sweep.cases import make_cases
from sitl.sweep.spec import load_spec
from sitl.sweep.verdict import judge

SPEC = Path(__file__).resolve().parents[1] / "sitl" / "sweep" / "specs" / "passivity.toml"


@functools.lru_cache(maxsize=None)
def _told_cases(tmp_dir):
    text = SPEC.read_text().replace("[params.sensor_latency_s]", "[params.sensor_latency_known_s]")
    p = Path(tmp_dir) / "passivity-told.toml"
    p.write_text(text)
    spec = load_spec(str(p), groups=["tank:wrench-only"])
    return {c.env: c for c in make_cases(spec)}


def _fly_env(tmp_path_factory, env):
    d = tmp_path_factory.getbasetemp()
    c = _told_cases(str(d))[env]
    assert c.values.get("sensor_latency_known_s") and not c.values.get("sensor_noise_scale")
    res = run_inproc(load_config(), c.scenario)
    return res, judge(res)


def test_an_impact_under_8_ms_of_told_latency_generates_no_energy_over_any_interval(tmp_path_factory):
    """env 29: 16 kN/m wall, impact at 0.72 s; 3.65 mJ over 0.716-0.740 s
    with the booking L late (the tank paid 8 ms after the truth)."""
    res, v = _fly_env(tmp_path_factory, 29)
    assert v["contact_made"] and v["stable"]
    assert v["max_generation_J"] <= v["passive_tol_J"], v["max_generation_J"]   # measured 0.75 mJ, 0.007 mJ with the corrected booking twist
    # the booking ahead did act (it is what moved the tank in time)
    assert np.abs(res.record.out["tank"]["ahead_J"][: res.record.n]).max() > 1e-4


def test_a_slow_force_change_under_4_ms_of_told_latency_stays_passive(tmp_path_factory):
    """env 190: 400 N/m wall; 1.21 mJ over 3.70-3.88 s from the L-late
    booking of the tracking port's changing power (L x dP ~ 4 ms x 0.3 W)."""
    _, v = _fly_env(tmp_path_factory, 190)
    assert v["stable"] and v["max_generation_J"] <= v["passive_tol_J"], v["max_generation_J"]   # measured 0.01 mJ


def test_without_latency_the_prediction_ports_book_exactly_nothing():
    res = run_inproc(load_config(), load_scenario("paper-sim"))
    tk = res.record.out["tank"][: res.record.n]
    assert np.all(tk["ahead_J"] == 0.0)


def test_what_is_booked_ahead_is_taken_back_so_the_tank_pays_each_period_once():
    """The early booking must be a shift in time, never a second payment: the
    running sum of the ahead terms is at every step only the estimate still
    outstanding (at most the last L + 1 periods' port work), while a booking
    never taken back would sum to the ports' whole net work (0.36 J here)."""
    L_s, Ts = 0.008, 1.0 / 250.0
    cfg = load_config(sets=[f"sensor.latency_s={L_s}", f"controller.state_latency_s={L_s}", "sensor.enabled=false"])
    res = run_inproc(cfg, load_scenario("paper-sim"))
    tk = res.record.out["tank"][: res.record.n]
    ahead = tk["ahead_J"]
    exact = tk["port_energy_J"] - ahead - tk["kept_J"]     # the measured, L-late booking of each period (kept: an overpayment, test_latency_passivity)
    assert np.count_nonzero(ahead) > 0.9 * ahead.size      # it acted all flight
    outstanding = np.cumsum(ahead)
    bound = (round(L_s / Ts) + 1) * np.abs(exact).max()
    assert np.abs(outstanding).max() <= bound, (np.abs(outstanding).max(), bound)
    assert abs(exact.sum()) > 20 * bound                   # the test can tell a second payment
