"""What hexa says about a flight is true: a vehicle that loses control is
reported as lost (exit 3, the reason named), never as completed; the app
stops commanding it and the autopilot's failsafe lands it."""
from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from offboard.config import load_config
from offboard.mission import load_scenario
from offboard.safety import LossOfControl
from sitl.inproc import run_inproc
from sitl.linked import fly_linked, run_sim
from sitl.verdict import truth_loss_of_control
from offboard.control.records import MEASURED, new
from sitl.world import TRUTH

# true rotors weaker than the controller's model (4.2 N of 16 N; hover needs
# 3.84 N): the vehicle saturates, tips over and falls
WEAK = ["scenario.plant.rotor_max_thrust_N=4.2"]


def _level_state(p=(0.0, 0.0, -1.5)):
    x = new(MEASURED)
    x["position"] = p
    x["q"] = [1.0, 0.0, 0.0, 0.0]
    return x


def _tilted(deg):
    x = _level_state()
    a = math.radians(deg) / 2
    x["q"][:2] = math.cos(a), math.sin(a)
    return x


@pytest.fixture(scope="module")
def detector():
    cfg, sc = load_config(None), load_scenario("paper-sim")
    return LossOfControl(cfg.safety, sc, 1 / 250)


def test_tilt_beyond_the_envelope_is_a_loss_of_control(detector):
    assert detector.check(_tilted(70.0), 0) == ""
    why = detector.check(_tilted(80.0), 0)
    assert "80 deg" in why and "75 deg" in why
    assert "attitude" in detector.check(_tilted(180.0), 0)


def test_all_rotors_saturated_longer_than_the_limit_is_a_loss_of_control(detector):
    detector.reset()
    x = _level_state()
    n_ok = int(1.0 * 250) - 1        # 1.0 s of 4 ms periods, less one for rounding
    assert all(detector.check(x, 0b111111) == "" for _ in range(n_ok))
    assert "all six rotors" in detector.check(x, 0b111111)
    detector.reset()
    # five of six at a limit is not "nothing left": never trips
    assert all(detector.check(x, 0b011111) == "" for _ in range(3 * n_ok))
    # an interruption restarts the clock
    detector.reset()
    for _ in range(n_ok):
        detector.check(x, 0b111111)
    detector.check(x, 0)
    assert all(detector.check(x, 0b111111) == "" for _ in range(n_ok))


def test_leaving_the_scenario_box_or_a_non_finite_state_is_a_loss_of_control(detector):
    detector.reset()
    assert detector.check(_level_state((1.0, 0.0, -1.5)), 0) == ""
    assert "outside the scenario" in detector.check(_level_state((0.0, 9.0, -1.5)), 0)
    x = _level_state()
    x["velocity"][0] = math.nan
    assert "not finite" in detector.check(x, 0)


def test_a_falling_true_vehicle_is_a_ground_impact():
    cfg, sc = load_config(None), load_scenario("paper-sim")
    t = np.arange(200) / 250
    tr = np.zeros(200, TRUTH)
    st = tr["state"]
    st["q"][:, 0] = 1.0
    z = -1.5 + 0.5 * 9.81 * t ** 2                 # free fall from 1.5 m
    st["position"][:, 2] = np.minimum(z, -0.05)
    st["velocity"][:, 2] = np.where(z < -0.05, 9.81 * t, 0.0)
    k, why = truth_loss_of_control(cfg, sc, t, tr)
    assert k > 0 and "ground impact" in why and "(truth)" in why
    assert st["position"][k, 2] > -0.3
    st["velocity"][:, 2] = 0.0                       # the same heights, at rest: no impact
    assert truth_loss_of_control(cfg, sc, t, tr) == (-1, "")


def test_a_vehicle_that_tips_over_in_process_is_reported_lost_not_completed():
    cfg = load_config(None)
    sc = load_scenario("paper-sim", WEAK + ["scenario.duration_s=6"])
    s = run_inproc(cfg, sc).summary
    assert s["verdict"] == "lost_control", s.get("verdict_reason")
    assert "attitude" in s["verdict_reason"] or "rotors" in s["verdict_reason"]
    ok = run_inproc(cfg, load_scenario("paper-sim", ["scenario.duration_s=6"])).summary
    assert ok["verdict"] == "completed" and ok["verdict_reason"] == ""


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_the_app_stops_commanding_a_vehicle_out_of_control_and_the_failsafe_lands_it():
    cfg = load_config(None, ["log.enabled=false", "telemetry.enabled=false"])
    sc = load_scenario("paper-sim", WEAK + ["scenario.duration_s=6"])
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", plant_settle_s=30.0))
    assert res.status == "lost_control", res.message
    assert "LOST CONTROL" in res.message
    assert res.n_flight < app.n_flight            # it did not fly on to the end
    assert not ap.armed                           # the autopilot's failsafe landed and disarmed it
    s = run_sim(cfg, sc, "udp").summary
    assert s["verdict"] == "lost_control"


@pytest.mark.slow
def test_hexa_sim_of_a_crash_exits_3_with_one_verdict_line(tmp_path):
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "offboard.cli", "sim", "--transport", "inproc", "--no-log",
                        "--no-telemetry", "--json", str(out), *sum((["--set", s] for s in WEAK), [])],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr
    assert r.stdout.strip().splitlines()[-1].startswith("verdict: lost control (")
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in r.stderr
    assert json.loads(out.read_text())["verdict"] == "lost_control"
