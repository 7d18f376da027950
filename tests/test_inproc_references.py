"""The in-process loop's references, filled block-wise for speed, are the
mission's own, period by period, for every built-in scenario and the
varied scenarios of the sweeps."""
import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.records import REFERENCE
from offboard.mission import Mission, builtin_scenarios, effective_config, load_scenario
from sitl.inproc import fill_references
from sitl.sweep.cases import make_cases
from sitl.sweep.spec import load_spec


def _scenarios():
    out = [load_scenario(name) for name in builtin_scenarios()]
    for spec in ("robustness", "passivity", "fault-matrix"):
        out += [c.scenario for c in make_cases(load_spec(spec, samples=6) if spec != "fault-matrix"
                                                else load_spec(spec))[:6]]
    # a sinusoidal force and a ramp into a tracking phase
    out.append(load_scenario("paper-sim"))
    return out


@pytest.mark.parametrize("sc", _scenarios(), ids=lambda sc: sc.name)
def test_block_filled_references_equal_the_mission_period_by_period(sc):
    cfg = effective_config(load_config(), sc)
    mis = Mission(sc)
    Ts = 1.0 / cfg.controller.rate_hz
    n = int(round(sc.duration_s / Ts))
    slow = np.zeros(n, REFERENCE)
    slow_ph = np.zeros(n, np.int64)
    for k in range(n):
        mis.reference(k * Ts, slow[k])
        slow_ph[k] = mis.phase_index(k * Ts)
    fast = np.zeros(n, REFERENCE)
    fast_ph = np.zeros(n, np.int64)
    fill_references(Mission(sc), Ts, n, fast, fast_ph)
    assert fast.tobytes() == slow.tobytes()
    assert np.array_equal(fast_ph, slow_ph)
