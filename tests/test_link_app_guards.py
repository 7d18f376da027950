"""What the app checks and does so that a hostile or unlucky link never flies
the vehicle on bad grounds: it asks the autopilot what it is before arming
(a PX4 that ignores the actuator stream is refused, the zenoh transport
named), it shows the autopilot's own reason for a refusal, its take-over
survives lost commands, it never commands from a state older than
``link.max_state_age_s`` and it stops when it stalled longer than
``link.stall_timeout_s``; what the link delivered reaches the flight log."""
from __future__ import annotations

import asyncio
import re
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.flightlog.reader import read_flight
from offboard.flightlog.recorder import ULogSink
from offboard.flightlog.report import report_text
from offboard.flightlog.reader import summary_from_log
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.autopilot import streams
from sitl.linked import fly_linked

from link_faults import FaultyTransport, fly_against_a_plant_process, msgid

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def _short(d=3.0):
    return load_config(), load_scenario("paper-sim", [f"scenario.duration_s={d}"])


@pytest.mark.parametrize("version, caps, says", [
    ((1, 14, 0), streams.CAPABILITIES, "PX4 v1.14.0 ignores SET_ACTUATOR_CONTROL_TARGET"),
    ((1, 13, 3), streams.CAPABILITIES & ~(1 << 10), "does not advertise the actuator-target capability"),
])
def test_the_app_refuses_a_px4_that_would_ignore_the_rotor_stream_and_names_the_zenoh_transport(
        monkeypatch, version, caps, says):
    monkeypatch.setattr(streams, "PX4_VERSION", version)
    monkeypatch.setattr(streams, "CAPABILITIES", caps)
    res, ap, app = asyncio.run(fly_linked(*_short()))
    assert res.status == "refused" and says in res.message
    assert "zenoh" in res.message
    assert not ap.armed and ap.steps_total == 0 and ap.mode_name == "AUTO_LOITER"


def test_a_refusal_says_the_autopilots_reason_not_a_result_number():
    # too short a setpoint stream: PX4 takes OFFBOARD while disarmed, refuses at ARM
    res, ap, app = asyncio.run(fly_linked(*_short(), app_kwargs={"prime_s": 0.2}))
    assert res.status == "refused"
    assert res.message.startswith("arming refused by the autopilot: Arming denied: offboard signal lost")
    assert "(denied)" in res.message and "result" not in res.message
    assert not ap.armed


def test_the_take_over_survives_lost_offboard_and_arm_commands():
    dropped = []

    def lose_first_commands(datagrams):
        out = []
        for d in datagrams:
            if msgid(d) == mav.MAVLINK_MSG_ID_COMMAND_LONG:
                m = mav.MAVLink(None).parse_buffer(d)[0]
                if m.command in (mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM) and \
                        sum(1 for c in dropped if c == m.command) < 2:
                    dropped.append(m.command)
                    continue
            out.append(d)
        return out
    cfg, sc = _short()
    res, ap, app = asyncio.run(fly_linked(cfg, sc, wrap_plant_transport=lambda t: FaultyTransport(t, rx_hook=lose_first_commands)))
    assert dropped.count(mav.MAV_CMD_DO_SET_MODE) == 2 and dropped.count(mav.MAV_CMD_COMPONENT_ARM_DISARM) == 2
    assert res.status == "completed", res.message
    assert not any(t.startswith("Failsafe") for _, t in ap.events)


class StallAt:
    """Blocks the event loop (the app and, in one process, the plant) once."""

    def __init__(self, t_s, stall_s):
        self.t_s, self.stall_s, self.done = t_s, stall_s, False

    def on_row(self, rec, i):
        if not self.done and rec.t[i] >= self.t_s:
            self.done = True
            time.sleep(self.stall_s)


def test_states_queued_behind_a_stall_are_never_commanded_and_the_flight_goes_on():
    cfg = load_config()
    # the wall-clock limit well above this shared VM's own stalls: only the age gate is under test
    res, app, plant_out = fly_against_a_plant_process(sets=["scenario.duration_s=3.0"], sinks=[StallAt(1.5, 0.12)],
                                                      state_timeout_s=1.0)
    assert res.status == "completed", res.message
    st = app.stats
    assert st["late"] >= 5                                     # ~30 states queued up during 120 ms
    assert st["max_state_age_ms"] <= cfg.link.max_state_age_s * 1e3
    # newer states were queued behind every late one: none is answered later
    # (the plant would see a command for an older state after a newer one)
    assert "out of order" not in plant_out, plant_out[-600:]
    assert st["late_answered"] == 0


def test_a_stall_longer_than_the_stall_timeout_stops_the_commands():
    cfg = load_config()
    res, app, _ = fly_against_a_plant_process(sets=["scenario.duration_s=3.0"], sinks=[StallAt(1.5, 0.5)],
                                              land_timeout_s=20.0)
    assert res.status == "failsafe", res.message
    assert "stalled" in res.message or "no new state" in res.message
    assert app.stats["max_state_age_ms"] <= cfg.link.max_state_age_s * 1e3
    assert app.rec.view("t")[res.n_flight - 1] < 2.0          # nothing computed after the stall was commanded


def test_link_statistics_reach_the_flight_log_and_its_report(tmp_path):
    cfg, sc = _short(3.0)
    lost = {"n": 0}

    def lose(datagrams):
        out = []
        for d in datagrams:
            if msgid(d) == mav.MAVLINK_MSG_ID_ODOMETRY:
                lost["n"] += 1
                if lost["n"] in (500, 600, 601):
                    continue
                if lost["n"] == 700:
                    b = bytearray(d)
                    b[20] ^= 0xFF
                    out.append(bytes(b))                        # a bad CRC
                    continue
            out.append(d)
        return out
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, transport="udp", lockstep=True)
    res, ap, app = asyncio.run(fly_linked(cfg, sc, sinks=[sink], wrap_app_transport=lambda t: FaultyTransport(t, rx_hook=lose)))
    sink.close()
    assert res.status == "completed", res.message
    fl = read_flight(tmp_path / "f.ulg")
    lk = fl.link
    assert lk["received"][-1] > 700 and lk["lost"][-1] == 4 and lk["bad_crc"][-1] == 1
    assert lk["late"][-1] == 0 and lk["bad_signature"][-1] == 0
    assert 0.0 <= lk["state_age_ms"][-1] < 50.0
    text = report_text(fl, summary_from_log(fl))
    assert "link " in text and " lost" in text and "1 bad CRC" in text


class SlowWarmUp:
    """A sink whose warm-up (in the preflight, on the event loop) takes as
    long as a cold kernel load on a busy machine: meanwhile the plant's
    states pile up in the app's socket."""

    def __init__(self, stall_s):
        self.stall_s = stall_s

    def warm(self):
        time.sleep(self.stall_s)

    def on_row(self, rec, i):
        pass


def test_a_backlog_of_states_after_a_preflight_stall_does_not_cut_the_setpoint_stream_short():
    # the app answers the queued states in a burst: it must count the stream
    # from when its first answer left (the autopilot's clock then), not from
    # the old states' times.  Counted from those, the priming ends up to the
    # stall too early: the app refuses itself (too few TIMESYNC answers in it
    # to measure the state's age) or PX4 sees a stream shorter than 1 s at
    # ARM and refuses ("no setpoint stream > 2 Hz for > 1 s") -- both seen
    res, app, plant_out = fly_against_a_plant_process(sets=["scenario.duration_s=1.0"], sinks=[SlowWarmUp(0.6)],
                                                      state_timeout_s=1.0)
    assert "Arming denied" not in plant_out
    assert res.status == "completed", res.message


def test_a_stall_against_a_lockstep_plant_process_delays_the_flight_and_changes_nothing_else():
    # the plant waits for the answer to its last state: that state reaches the
    # app late (behind the app's 150 ms stall) but stays the newest, so it is
    # answered half a period later -- no skipped answer, no plant running on
    # without the app, no watchdog trip
    res, app, plant_out = fly_against_a_plant_process(sets=["scenario.duration_s=1.5"], sinks=[StallAt(0.5, 0.15)],
                                                      lockstep=True, state_timeout_s=1.0)
    assert res.status == "completed", res.message
    m = re.search(r"(\d+) of (\d+) offboard periods answered in time", plant_out)
    assert m and int(m.group(1)) == int(m.group(2)) > 0, plant_out[-400:]
    assert app.stats["late"] >= 1 and app.stats.get("late_answered", 0) == app.stats["late"]
    t = app.rec.view("t")[:res.n_flight]
    assert np.allclose(np.diff(t), app.Ts)                  # every period flown, in order
