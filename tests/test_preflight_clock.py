"""The pre-flight rules run on the autopilot's clock (the states' time_usec),
as PX4's own setpoint-stream rule does: the app measures the state rate on
N states' stamps and primes by answering each state for ``prime_s`` of that
clock.  On a vehicle (real time) that is wall time; a lockstep plant lets it
pass as fast as the two answer each other, stepping its frozen clock on each
answer.  PX4's rule itself -- no OFFBOARD arming without a setpoint stream
> 2 Hz for > 1 s -- is still the plant's, and an app that does not prime is
refused.  After the landing the app waits for the autopilot's auto-disarm
(COM_DISARM_LAND) and asks for a disarm only when none came."""
from __future__ import annotations

import asyncio
import re

import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.autopilot.commander import Mode
from sitl.link_faults import FaultyTransport, msgid
from sitl.linked import fly_linked

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def _short(d=1.0, *sets):
    return load_config(None, ["telemetry.enabled=false", *sets]), load_scenario("paper-sim", [f"scenario.duration_s={d}"])


def _offboard_after_stream_us(ap):
    """Autopilot time from the first setpoint of the stream to OFFBOARD (commander's own clock)."""
    t_offboard = [t for t, text in ap.events if text.startswith("mode OFFBOARD")]
    assert t_offboard, ap.events
    return t_offboard[0] * 1e6 - ap.commander_stream_start_us


def _watch_stream_start(ap):
    """Remember when the commander saw the setpoint stream start (PX4's 1 s rule counts from there)."""
    c = ap.commander
    orig = c.note_setpoint

    def note(kind, now_us):
        orig(kind, now_us)
        if not hasattr(ap, "commander_stream_start_us"):
            ap.commander_stream_start_us = c.sp_stream_start_us
    c.note_setpoint = note


def _fly(cfg, sc, realtime=False, **kw):
    box = {}
    orig = fly_linked

    async def run():
        from sitl import autopilot as apmod
        real = apmod.Autopilot

        class Watched(real):
            def __init__(self, *a, **k):
                super().__init__(*a, **k)
                _watch_stream_start(self)
                box["ap"] = self
        apmod.Autopilot = Watched
        try:
            return await orig(cfg, sc, realtime=realtime, **kw)
        finally:
            apmod.Autopilot = real
    res, ap, app = asyncio.run(run())
    return res, ap, app


def test_lockstep_priming_lasts_prime_s_of_plant_time_and_the_plant_steps_on_each_answer():
    cfg, sc = _short()
    res, ap, app = _fly(cfg, sc)
    assert res.status == "completed" and res.n_flight == app.n_flight
    # PX4's rule held on the autopilot's clock: >= prime_s of setpoints before OFFBOARD
    assert _offboard_after_stream_us(ap) >= app.prime_s * 1e6
    # ... and that time passed on the app's answers, one period each (not on the wall clock)
    assert ap.frozen_steps >= 0.9 * app.prime_s / app.Ts
    assert ap.steps_total > 0 and ap.commander.mode is not Mode.OFFBOARD


def test_realtime_priming_waits_prime_s_of_the_autopilots_wall_clock():
    cfg, sc = _short(0.5)
    res, ap, app = _fly(cfg, sc, realtime=True)
    assert res.status == "completed"
    assert ap.frozen_steps == 0                      # a real-time plant never steps on answers
    assert _offboard_after_stream_us(ap) >= app.prime_s * 1e6
    # the app's own wall clock: from its preflight verdict to OFFBOARD, at least prime_s
    t_ok = [t for t, e in res.events if e.startswith("preflight ok")][0]
    t_off = [t for t, e in res.events if e == "autopilot mode OFFBOARD"][0]
    assert t_off - t_ok >= 0.95 * app.prime_s


def test_an_app_that_does_not_prime_is_refused_by_the_plants_setpoint_stream_rule():
    cfg, sc = _short()

    def no_priming(app):
        app._answer_prime = lambda tu, x: None
        app._last_prime_wall = float("inf")          # the 20 ms floor of the stream never fires
        app._primed_without_stream = True

        async def primed():
            return None
        app._wait_primed = primed
        app._check_state_clock = lambda: None        # (the latency envelope is judged after priming)
    res, ap, app = _fly(cfg, sc, on_app=no_priming)
    assert res.status == "refused"
    assert "offboard signal lost" in res.message or "no setpoint stream" in res.message, res.message
    assert not ap.armed and ap.steps_total == 0


def test_the_state_rate_is_measured_on_the_states_stamps():
    # every other ODOMETRY lost on the way: 125 Hz of a 250 Hz stream, refused before arming
    n = {"odom": 0}

    def drop_every_other(datagrams):
        out = []
        for d in datagrams:
            if msgid(d) == mav.MAVLINK_MSG_ID_ODOMETRY:
                n["odom"] += 1
                if n["odom"] % 2:
                    continue
            out.append(d)
        return out
    cfg, sc = _short()
    res, ap, app = _fly(cfg, sc, wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=drop_every_other))
    assert res.status == "refused"
    got = re.match(r"the fused state arrives at (\d+) Hz, the controller needs 250 Hz", res.message)
    assert got and 110 <= int(got.group(1)) <= 140, res.message
    assert not ap.armed


@pytest.mark.parametrize("disarm_land_s, says", [(2.0, "Disarmed (landed: auto-disarm)"), (0.0, "Disarmed (commanded)")])
def test_after_landing_the_app_asks_for_a_disarm_only_when_the_autopilot_does_not_disarm(disarm_land_s, says):
    cfg, sc = _short()
    res, ap, app = _fly(cfg, sc, plant_kwargs={"params": {"COM_DISARM_LAND": disarm_land_s}})
    assert res.status == "completed" and not ap.armed
    disarms = [text for _, text in ap.events if text.startswith("Disarmed")]
    assert disarms == [says]


def test_a_stall_in_the_priming_restarts_its_count_as_px4s_stream_rule_does():
    # the app stalls 0.7 s (a compile, a busy machine) after 50 primed states: the
    # plant's frozen clock runs on, PX4 sees a gap > 0.5 s and restarts the stream;
    # the app must count prime_s again from there, or its ARM is refused
    import time as _time
    cfg, sc = _short()

    def stall_once(app):
        orig = app._answer_prime
        n = {"k": 0}

        def answer(tu, x):
            n["k"] += 1
            if n["k"] == 50:
                _time.sleep(0.7)
            orig(tu, x)
        app._answer_prime = answer
    res, ap, app = _fly(cfg, sc, on_app=stall_once)
    assert res.status == "completed", res.message
    assert ap.commander.sp_stream_start_us > ap.commander_stream_start_us      # the plant did restart the stream
