"""The plant's mode/arming/failsafe state machine on its own (no MAVLink, no
physics): PX4's boot mode, refusal points, offboard-loss actions and the
return to the mode last requested."""
from __future__ import annotations

import pytest

from sitl.autopilot.commander import (SP_ACTUATOR, Commander, CommanderParams, Mode, Result, Status)

S = 1_000_000     # us


def _stream(c, t0, t1, dt=20_000):
    t = t0
    while t <= t1:
        c.note_setpoint(SP_ACTUATOR, t)
        t += dt
    return t1


def test_boots_in_hold_accepts_offboard_disarmed_and_refuses_at_arm_without_a_stream():
    said = []
    c = Commander(on_event=lambda text, level: said.append(text))
    assert c.mode is Mode.AUTO_LOITER and c.status(0) is Status.STANDBY
    assert c.request_mode(Mode.OFFBOARD, 0).ok
    assert c.status(0) is Status.UNINIT
    v = c.request_arm(0)
    assert v.result is Result.DENIED and "offboard signal" in v.reason and said[-1] == v.reason
    _stream(c, 0, int(1.2 * S))
    assert c.status(int(1.2 * S)) is Status.STANDBY and c.request_arm(int(1.2 * S)).ok
    assert c.armed and c.mode is Mode.OFFBOARD and c.status(int(1.2 * S)) is Status.ACTIVE


def test_armed_offboard_without_a_stream_is_temporarily_rejected():
    c = Commander()
    assert c.request_arm(0).ok                      # in Hold
    assert c.request_mode(Mode.OFFBOARD, S).result is Result.TEMPORARILY_REJECTED
    assert c.mode is Mode.AUTO_LOITER


@pytest.mark.parametrize("action, mode", [(0, Mode.AUTO_RTL), (1, Mode.AUTO_RTL), (3, Mode.AUTO_RTL),
                                          (4, Mode.AUTO_LAND), (5, Mode.AUTO_LOITER)])
def test_offboard_loss_takes_com_obl_rc_act_at_com_of_loss_t_and_a_disarm_returns_to_offboard(action, mode):
    c = Commander(CommanderParams(offboard_loss_timeout_s=0.5, offboard_loss_action=action))
    c.request_mode(Mode.OFFBOARD, 0)
    t = _stream(c, 0, int(1.2 * S))
    assert c.request_arm(t).ok
    c.update(t + 400_000, landed=False)
    assert c.mode is Mode.OFFBOARD and not c.failsafe           # within COM_OF_LOSS_T
    c.update(t + 510_000, landed=False)
    assert c.failsafe and c.mode is mode and c.status(t) is Status.CRITICAL
    assert c.user_mode is Mode.OFFBOARD
    # landed: auto-disarm after COM_DISARM_LAND, then back in the mode last requested
    c.update(t + 5 * S, landed=True)
    c.update(t + 5 * S + int(2.1 * S), landed=True)
    assert not c.armed and not c.failsafe and c.mode is Mode.OFFBOARD


def test_disarm_in_the_air_is_refused_unless_forced_and_terminate_disarms():
    c = Commander(CommanderParams(offboard_loss_action=6))
    c.request_arm(0)
    c.update(S, landed=False)
    assert c.request_disarm(S, landed=False).result is Result.DENIED and c.armed
    assert c.request_disarm(S, landed=False, forced=True).ok and not c.armed
    c.request_mode(Mode.OFFBOARD, 2 * S)
    t = _stream(c, 2 * S, 4 * S)
    c.request_arm(t)
    c.update(t + 2 * S, landed=False)
    assert not c.armed                                          # COM_OBL_RC_ACT 6: flight termination
