"""Link loss mid-contact: the plant's failsafe (hold, land, disarm) engages
within COM_OF_LOSS_T, the vehicle ends disarmed on the ground, and the app
stops commanding and says what happened."""
from __future__ import annotations

import asyncio

import pytest

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.linked import fly_linked

from link_faults import FaultyTransport

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

CUT_AT_S = 7.0      # pushing on the wall with 10 N


class CutAt:
    """A sink that cuts the wrapped link once the flight reaches t_cut."""

    def __init__(self, t_cut: float, rx: bool):
        self.t_cut, self.rx = t_cut, rx
        self.link = None
        self.t_last = None

    def wrap(self, transport):
        self.link = FaultyTransport(transport)
        return self.link

    def on_row(self, rec, i):
        if rec.t[i] >= self.t_cut and not self.link.cut_tx:
            self.t_last = rec.t[i]
            self.link.cut_tx = True
            self.link.cut_rx = self.rx


def _fly(rx_too: bool, **app_kwargs):
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=12.0"])
    cut = CutAt(CUT_AT_S, rx_too)
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", sinks=[cut], wrap_app_transport=cut.wrap,
                                          app_kwargs=app_kwargs, plant_settle_s=30.0))
    return res, ap, cut, cfg


def _failsafe_times(ap):
    ev = {text.split(" (")[0]: t for t, text in ap.events}
    return ev, [t for t, text in ap.events if "offboard setpoints lost" in text]


def test_losing_the_commands_mid_contact_hands_over_to_the_failsafe_that_lands_and_disarms():
    res, ap, cut, cfg = _fly(rx_too=False)
    # the plant: hold within COM_OF_LOSS_T of the last command, then land, then disarm on the ground
    t_run0 = ap._run_start_us * 1e-6
    ev, lost = _failsafe_times(ap)
    assert len(lost) == 1
    t_lost = lost[0] - t_run0
    timeout = cfg.link.offboard_timeout_s
    assert cut.t_last < t_lost <= cut.t_last + timeout + 2 * ap.Ts
    texts = [t for _, t in ap.events]
    i_hold = next(i for i, t in enumerate(texts) if "mode AUTO_LOITER" in t)
    i_land = next(i for i, t in enumerate(texts) if "mode AUTO_LAND" in t)
    i_disarm = next(i for i, t in enumerate(texts) if t.startswith("disarmed"))
    assert i_hold < i_land < i_disarm
    assert not ap.armed and ap.landed and ap.plant.on_ground
    assert ap.plant.pos[2] > -0.2                              # on its feet (NED, ground at z = 0)
    # the app: stopped commanding when the autopilot took over, and said so
    assert res.status == "failsafe"
    assert "left OFFBOARD" in res.message and "AUTO_LOITER" in res.message
    assert "failsafe" in res.message and "landed and disarmed" in res.message
    assert res.n_flight < int(round(12.0 / ap.Ts))            # the scenario did not go on


def test_losing_the_whole_link_trips_the_app_watchdog_and_the_plant_still_lands():
    res, ap, cut, cfg = _fly(rx_too=True, state_timeout_s=0.3, link_lost_s=1.0)
    ev, lost = _failsafe_times(ap)
    assert len(lost) == 1
    assert not ap.armed and ap.landed
    assert res.status == "failsafe"
    assert "state stale" in res.message and "commands stopped" in res.message.lower()
    assert "link lost" in res.message
