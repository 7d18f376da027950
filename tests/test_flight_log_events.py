"""The flight log holds every event until disarm: the app's (mode, arming,
failsafe trips) and those derived from the rows (phase, contact, tank gate,
saturation), and it keeps recording the state while the autopilot lands,
so its last rows show the vehicle on the ground.  Judged from the
simulator's truth and from pyulog reading the file."""
from __future__ import annotations

import numpy as np
import pytest
from pyulog import ULog

from offboard.config import load_config
from offboard.flightlog.events import EXTRA_PHASES, PHASE_FAILSAFE, EventDeriver, phase_names
from offboard.flightlog.reader import read_flight, summary_from_log
from offboard.flightlog.recorder import ULogSink
from offboard.flightlog.report import list_flights
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.linked import run_sim
from sitl.loop import TRUTH

from link_faults import FaultyTransport

CUT_AT_S = 7.0


class CutAt:
    """Cuts the app's outgoing link once the flight reaches t_cut (the autopilot
    loses its setpoints: its failsafe holds, lands, disarms)."""

    def __init__(self, t_cut: float):
        self.t_cut, self.link, self.t_last = t_cut, None, None

    def wrap(self, transport):
        self.link = FaultyTransport(transport)
        return self.link

    def on_row(self, rec, i):
        if rec.t[i] >= self.t_cut and not self.link.cut_tx:
            self.t_last = float(rec.t[i])
            self.link.cut_tx = True


@pytest.fixture(scope="module")
def failsafe_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=12.0"])
    cut = CutAt(CUT_AT_S)
    sink = ULogSink.for_flight(cfg, sc, transport="udp", log_dir=d, truth=TRUTH)
    res = run_sim(cfg, sc, "udp", sinks=[cut, sink], wrap_app_transport=cut.wrap, plant_settle_s=30.0)
    sink.close(res.summary)
    return d, sink.path, res, cut


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_failsafe_log_names_the_trip_the_failsafe_landing_and_disarm(failsafe_log):
    d, path, res, cut = failsafe_log
    msgs = [(m.timestamp / 1e6, m.log_level_str(), m.message) for m in ULog(str(path)).logged_messages]
    texts = [m[2] for m in msgs]

    def first(pred):
        return next(i for i, t in enumerate(texts) if pred(t))
    i_trip = first(lambda t: "left OFFBOARD" in t)
    assert msgs[i_trip][1] == "ERROR"
    # the autopilot's failsafe mode (hold, return or land, whichever it picks), landing, disarm
    i_fs_mode = first(lambda t: t.startswith("autopilot mode ") and t != "autopilot mode OFFBOARD"
                      and texts.index(t) > texts.index("autopilot mode OFFBOARD"))
    i_ground = first(lambda t: t in ("landed", "autopilot: landed", "autopilot: Landing detected"))
    i_disarm = first(lambda t: t == "disarmed")
    assert i_fs_mode <= i_trip < i_ground < i_disarm
    i_phase = first(lambda t: t.startswith("phase ") and " failsafe " in t)
    assert i_trip < i_phase < i_disarm
    # the app's events are at flight time: the trip comes after the cut
    assert cut.t_last < msgs[i_trip][0] < cut.t_last + 1.0


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_failsafe_log_is_listed_with_its_verdict_not_as_passive_or_completed(failsafe_log):
    d, path, res, cut = failsafe_log
    assert res.summary["verdict"] == "link_failsafe"
    row = next(r for r in list_flights(d) if r["file"] == path.rsplit("/", 1)[-1])
    assert row["verdict"] == "link_failsafe" and "left OFFBOARD" in row["verdict_reason"]
    assert row["result"] not in ("passive", "active")


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_failsafe_log_records_until_disarm_with_the_vehicle_on_the_ground(failsafe_log):
    d, path, res, cut = failsafe_log
    f = read_flight(path)
    rec = f.record
    n_sc = len(f.phase_names)
    ph = rec.phase[:rec.n]
    fs = np.flatnonzero(ph == n_sc + PHASE_FAILSAFE)
    assert fs.size > 0 and fs[-1] == rec.n - 1                 # failsafe rows run to the end of the log
    assert rec.t[rec.n - 1] - rec.t[fs[0]] > 3.0              # hold + landing: seconds, not a stop at the trip
    # not commanded: outputs NaN; state and truth recorded
    assert np.isnan(rec.out["rotors"]["command"][fs]).all()
    assert np.isfinite(rec.meas["position"][fs]).all()
    # truth: the last rows show the vehicle at rest on the ground (NED, ground z = 0)
    tr = rec.truth[fs[-1] - 10:fs[-1] + 1]["state"]
    assert (tr["position"][:, 2] > -0.2).all()
    assert np.abs(tr["velocity"]).max() < 0.2
    # the summary is over the scenario's commanded rows only, and matches the flight's
    s = summary_from_log(f)
    assert s["sim_time_s"] == pytest.approx(res.summary["sim_time_s"])
    assert res.summary["sim_time_s"] < rec.t[fs[0]] + 0.01
    assert s["tank"]["min_J"] == pytest.approx(res.summary["tank"]["min_J"])


def test_an_in_process_contact_flight_logs_contact_and_phase_events_from_the_rows(tmp_path):
    cfg = load_config()
    sc = load_scenario("contact-10s")
    sink = ULogSink(tmp_path / "f.ulg", cfg, sc, truth=TRUTH)
    res = run_inproc(cfg, sc, sinks=[sink])
    sink.close(res.summary)
    texts = [m.message for m in ULog(str(tmp_path / "f.ulg")).logged_messages]
    assert any(t.startswith("contact regained") for t in texts)
    # every scenario phase is announced once, in order
    ph = [t.split()[2] for t in texts if t.startswith("phase ")]
    assert ph == [p.name for p in sc.phases]
    # the contact flag in the log is the one the events follow (first regain = first rising edge)
    out = read_flight(tmp_path / "f.ulg").record.out
    c = out["observer"]["contact"][:res.record.n] > 0.5
    k = int(np.flatnonzero(c[1:] & ~c[:-1])[0]) + 1
    t_ev = next(m.timestamp for m in ULog(str(tmp_path / "f.ulg")).logged_messages
                if m.message.startswith("contact regained")) / 1e6
    assert t_ev == pytest.approx(res.record.t[k], abs=1e-6)


def _deriver(gap=3):
    return EventDeriver(phase_names(["a", "b"]), 0.01, 0.0, 14.0, gap)


def test_saturation_is_one_episode_per_burst_naming_the_rotor_and_its_limit():
    d = _deriver(gap=3)
    n = 20
    t = np.arange(n) * 0.01
    sat = np.zeros(n)
    sat[5:8] = 0b000010                   # rotor 2
    sat[9] = 0b100010                     # a one-row gap (< gap): same episode, rotor 6 joins
    thrust = np.full((n, 6), 5.0)
    thrust[:, 1] = 0.0                    # rotor 2 held at 0 N
    thrust[:, 5] = 14.0                   # rotor 6 at max
    ev = d.rows(t, np.zeros(n, int), np.full(n, np.nan), np.full(n, np.nan), sat, thrust)
    sat_ev = [e for e in ev if "saturation" in e[2]]
    assert len(sat_ev) == 2
    assert "rotor 2 at 0 N (min)" in sat_ev[0][2] and sat_ev[0][0] == pytest.approx(0.05)
    assert "end" in sat_ev[1][2] and "rotors 2,6" in sat_ev[1][2] and sat_ev[1][0] == pytest.approx(0.12)


def test_rows_not_commanded_hold_the_flags_and_a_gate_closing_is_a_warning():
    d = _deriver()
    n = 6
    t = np.arange(n) * 0.01
    alpha = np.array([1, 1, 0, np.nan, np.nan, 0.0])
    contact = np.array([1, 1, 1, np.nan, np.nan, 1.0])
    fs = 2 + EXTRA_PHASES.index("failsafe")
    ev = d.rows(t, np.array([0, 0, 1, fs, fs, fs]), contact, alpha,
                np.array([0, 0, 0, np.nan, np.nan, 0]), np.zeros((n, 6)))
    gate = [e for e in ev if "gate" in e[2]]
    assert len(gate) == 1 and gate[0][1] == "WARNING" and gate[0][0] == pytest.approx(0.02)
    assert not [e for e in ev if "contact" in e[2]]
    assert [e[2].split()[2] for e in ev if e[2].startswith("phase")] == ["a", "b", "failsafe"]
