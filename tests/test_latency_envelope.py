"""The stack's latency envelope, end to end, judged from the plant's truth:
the plant delays the fused state and stamps it honestly (sample time), the
app measures the age (TIMESYNC on MAVLink, PX4's stamps on zenoh) and

- beyond the envelope refuses to arm: exit 2, the one line gives the measured
  age (within 20 % of the plant's true latency), the vehicle never armed;
- when the latency grows in flight (a plant fault) hands the vehicle to the
  autopilot's failsafe before it tilts 30 deg -- while without the check the
  same fault tips it over;
- inside the envelope never refuses nor trips (lockstep and real time)."""
from __future__ import annotations

import asyncio
import re

import numpy as np
import pytest

from offboard.app.session import EXIT_CODES
from offboard.app.state_clock import StateClock
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.linked import fly_linked

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _tilt_deg(q):
    """Angle between the body's down axis and gravity, deg (q: w, x, y, z rows)."""
    x, y = q[..., 1], q[..., 2]
    c = np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def _fly(sets, transport="udp", duration=3.0, realtime=False, scenario="paper-sim"):
    cfg = load_config(sets=list(sets))
    sc = load_scenario(scenario, [f"scenario.duration_s={duration}"])
    return asyncio.run(fly_linked(cfg, sc, transport, realtime, plant_settle_s=2.0))


@pytest.mark.parametrize("transport", ["udp", "zenoh"])
def test_a_state_older_than_the_envelope_refuses_the_arm_with_the_measured_age(transport):
    res, ap, app = _fly(["sensor.latency_s=0.03"], transport)
    true_ms = ap.state_age_us() / 1e3                     # the plant's delay: 8 periods of 4 ms
    assert res.status == "refused" and EXIT_CODES[res.status] == 2
    env_ms = app.cfg.link.max_state_latency_s * 1e3
    m = re.search(rf"fused state ([\d.]+) ms old \(jitter ([\d.]+) ms\).*envelope of {env_ms:.1f} ms", res.message)
    assert m, res.message
    assert abs(float(m.group(1)) - true_ms) <= 0.2 * true_ms, (m.group(1), true_ms)
    assert "\n" not in res.message
    assert not ap.armed and ap.steps_total == 0


GROW = ["sensor.latency_growth_s_per_s=0.02", "sensor.latency_growth_start_s=1.0", "sensor.latency_growth_max_s=0.2"]


def _growth_flight(transport="udp"):
    """The tilt (truth) of every row the app commanded: after the hand-over the
    autopilot first holds the last command for COM_OF_LOSS_T, as PX4 does."""
    res, ap, app = _fly(GROW, transport, duration=8.0)
    rec = res.record
    n = app._n_commanded
    tilt = _tilt_deg(rec.truth["state"]["q"][:n])
    return res, ap, app, tilt


@pytest.mark.parametrize("transport", ["udp", "zenoh"])
def test_latency_growing_in_flight_hands_over_to_the_failsafe_before_the_vehicle_tilts_30_deg(transport):
    res, ap, app, tilt = _growth_flight(transport)
    assert res.status == "failsafe" and "LATENCY" in res.message, res.message
    t_trip = float(re.search(r"at t = ([\d.]+) s", res.reason).group(1))
    # not before the true latency left the envelope (sensor call 0 is ~ flight t = 0)
    t_out = 1.0 + app.cfg.link.max_state_latency_s / 0.02
    assert t_out - 0.05 < t_trip < t_out + 1.0, t_trip
    assert np.nanmax(tilt) < 30.0, np.nanmax(tilt)
    # the autopilot's failsafe landed it, upright
    assert res.landed_disarmed and not ap.armed


def test_without_the_age_check_the_same_fault_tips_the_vehicle_over(monkeypatch):
    """The fault is real: with the verdict forced open the app flies on and
    the truth shows the vehicle past 30 deg (or the loss-of-control trip)."""
    monkeypatch.setattr(StateClock, "verdict", lambda self, a, j: "")
    res, ap, app, tilt = _growth_flight()
    assert "LATENCY" not in res.message
    assert np.nanmax(tilt) > 30.0 or res.status == "lost_control", (res.status, np.nanmax(tilt))


@pytest.mark.parametrize("transport, realtime, latency", [("udp", False, 0.008), ("zenoh", False, 0.008),
                                                            ("udp", True, 0.008), ("udp", False, 0.02)],
                         ids=["udp-lockstep", "zenoh-lockstep", "udp-realtime", "udp-lockstep-20ms"])
def test_inside_the_envelope_no_false_refusal_and_no_trip(transport, realtime, latency):
    res, ap, app = _fly([f"sensor.latency_s={latency}"], transport, realtime=realtime)
    assert res.status == "completed", res.message
    assert not any("LATENCY" in t for _, t in res.events)
    true_ms = ap.state_age_us() / 1e3
    ok = next(t for _, t in res.events if t.startswith("fused state within the latency envelope"))
    age = float(re.search(r"state age ([\d.]+) ms", ok).group(1))
    # the plant's delay + the loopback; TIMESYNC halves the round trip, so the
    # estimate may fall short of the truth by a few us when the two legs differ
    slack_ms = 0.05
    assert true_ms - slack_ms <= age < true_ms + 1.5, ok
    # the controller predicted with the measured age
    assert (true_ms - slack_ms) * 1e-3 <= float(app.fc.controller.params["state_latency_s"]) < true_ms * 1e-3 + 1.5e-3


def test_hexa_sim_refusing_a_late_state_exits_2_with_the_measured_age_in_one_line(tmp_path, capsys):
    """The operator's command says what ``hexa fly`` says: exit 2 and one line
    naming the measured age and the envelope, no flight."""
    from offboard.cli import main
    rc = main(["sim", "--no-log", "--no-telemetry", "--quiet", "--set", "sensor.latency_s=0.03",
               "--set", "scenario.duration_s=3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("hexa: refused:") and re.search(r"fused state [\d.]+ ms old", err[0]), err
