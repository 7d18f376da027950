"""Link loss mid-contact: the plant's failsafe engages at COM_OF_LOSS_T with
PX4's action for COM_OBL_RC_ACT (Position without RC falls back to Return;
Land; Hold), the vehicle ends disarmed on the ground and back in the mode
last requested, and the app stops commanding and says what happened."""
from __future__ import annotations

import asyncio

import numpy as np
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


def _fly(rx_too: bool, params=None, settle_s=30.0, **app_kwargs):
    cfg = load_config()
    sc = load_scenario("paper-sim", ["scenario.duration_s=12.0"])
    cut = CutAt(CUT_AT_S, rx_too)
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", sinks=[cut], wrap_app_transport=cut.wrap,
                                          app_kwargs=app_kwargs, plant_kwargs={"params": params or {}},
                                          plant_settle_s=settle_s))
    return res, ap, cut, cfg


def _failsafe_times(ap):
    return [t for t, text in ap.events if text.startswith("Failsafe activated")]


@pytest.mark.parametrize("action, mode", [(0, "AUTO_RTL"), (4, "AUTO_LAND")])
def test_losing_the_commands_mid_contact_hands_over_to_the_failsafe_that_lands_and_disarms(action, mode):
    res, ap, cut, cfg = _fly(rx_too=False, params={"COM_OBL_RC_ACT": action})
    # the plant: failsafe at COM_OF_LOSS_T after the last command, PX4's action, landed, disarmed
    t_run0 = ap._run_start_us * 1e-6
    lost = _failsafe_times(ap)
    assert len(lost) == 1
    t_lost = lost[0] - t_run0
    timeout = ap.params["COM_OF_LOSS_T"]
    assert timeout == cfg.link.offboard_timeout_s
    assert cut.t_last + timeout - 2 * ap.Ts < t_lost <= cut.t_last + timeout + 2 * ap.Ts
    texts = [t for _, t in ap.events]
    i_fs = next(i for i, t in enumerate(texts) if t.startswith("Failsafe activated"))
    i_mode = next(i for i, t in enumerate(texts) if t.startswith(f"mode {mode} (failsafe)"))
    i_landed = next(i for i, t in enumerate(texts) if t == "Landing detected")
    i_disarm = next(i for i, t in enumerate(texts) if t.startswith("Disarmed (landed: auto-disarm)"))
    assert i_fs < i_mode < i_landed < i_disarm
    assert not any(t.startswith("mode AUTO_LOITER") for t in texts[i_fs:i_disarm])
    assert not ap.armed and ap.landed and ap.plant.on_ground
    assert ap.plant.pos[2] > -0.2                              # on its feet (NED, ground at z = 0)
    if mode == "AUTO_RTL":                                     # came home (the start, 1.2 m off the wall)
        assert np.hypot(*(ap.plant.pos[0:2] - ap.home[0:2])) < 0.3
    # PX4: after the disarm the failsafe clears, back in the mode last requested
    assert ap.mode_name == "OFFBOARD" and not ap.failsafe
    # the app: stopped commanding when the autopilot took over, and said so
    assert res.status == "failsafe"
    assert "left OFFBOARD" in res.message and mode in res.message
    assert "failsafe" in res.message and "landed and disarmed" in res.message
    assert res.n_flight < int(round(12.0 / ap.Ts))            # the scenario did not go on


def test_offboard_loss_with_hold_as_the_action_holds_where_it_was():
    res, ap, cut, cfg = _fly(rx_too=False, params={"COM_OBL_RC_ACT": 5}, settle_s=0.5, land_timeout_s=1.5)
    texts = [t for _, t in ap.events]
    assert any(t.startswith("mode AUTO_LOITER (failsafe)") for t in texts)
    assert ap.armed and ap.failsafe and ap.mode_name == "AUTO_LOITER"
    pos_at_cut = res.record.view("meas")["position"][-1]
    assert np.linalg.norm(ap.plant.pos - pos_at_cut) < 0.2     # held near where the commands stopped
    assert res.status == "failsafe" and "still armed" in res.message and "take over manually" in res.message


def test_losing_the_whole_link_trips_the_app_watchdog_and_the_plant_still_lands():
    res, ap, cut, cfg = _fly(rx_too=True, state_timeout_s=0.3, link_lost_s=1.0)
    lost = _failsafe_times(ap)
    assert len(lost) == 1
    assert not ap.armed and ap.landed
    assert res.status == "failsafe"
    assert "state stale" in res.message and "commands stopped" in res.message.lower()
    assert "link lost" in res.message
