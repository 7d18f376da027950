"""The mission's reference, copied each period from its phase's constant
record with only the varying parts written over it, is the reference the
mission wrote field by field -- every period of every built-in scenario and
of varied sweep cases, into a record and into a row of a record array."""
import math

import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.records import REFERENCE
from offboard.geometry import euler_to_rot
from offboard.mission import Mission, builtin_scenarios, effective_config, excitation_offset, load_scenario
from sitl.sweep.cases import make_cases
from sitl.sweep.spec import load_spec


def _scenarios():
    out = [load_scenario(name) for name in builtin_scenarios()]
    for spec in ("robustness", "passivity", "fault-matrix"):
        out += [c.scenario for c in make_cases(load_spec(spec, samples=4) if spec != "fault-matrix"
                                                else load_spec(spec))[:4]]
    return out


def _field_by_field(mis, t, r):
    """Every field of the REFERENCE at t written out from the scenario (the
    mission's arithmetic as it was before the constant records)."""
    i = max(0, [k for k, t0 in enumerate(mis.t0) if t0 <= t][-1] if mis.t0[0] <= t else 0)
    ph = mis.phases[i]
    in_ramp = ph.ramp_s > 0 and i > 0 and t - ph.t0_s < ph.ramp_s
    if in_ramp:
        s = (t - ph.t0_s) / ph.ramp_s
        r["command_position"] = mis.pos[i - 1] + s * (mis.pos[i] - mis.pos[i - 1])
    else:
        r["command_position"] = mis.pos[i]
    r["command_rotation"] = mis.rot[i]
    ex = mis.excitation[i]
    if ex is not None and not in_ramp:
        d = excitation_offset(ex, t - ph.t0_s)
        r["command_position"] = mis.pos[i] + d[:3]
        if d[3] or d[4] or d[5]:
            Rd = euler_to_rot(d[3], d[4], d[5])
            r["command_rotation"] = mis.rot[i] @ Rd
            r["command_position"] = r["command_position"] + mis.rot[i] @ (Rd @ mis.r_tip - mis.r_tip)
    f = 0.0
    if ph.tracking:
        tr = t - ph.t0_s
        f = ph.force_N
        if ph.force_steps_N:
            for ts, fs in ph.force_steps_N:
                if tr >= ts:
                    f = fs
            f = float(f)
        elif ph.force_amp_N and ph.force_freq_hz:
            f += ph.force_amp_N * math.sin(2 * math.pi * ph.force_freq_hz * tr)
    r["force_cmd_N"] = f
    r["direction"] = mis.dirs[i]
    r["tracking"] = 1.0 if ph.tracking else 0.0
    r["tare"] = 1.0 if ph.tare else 0.0
    return i


@pytest.mark.parametrize("sc", _scenarios(), ids=lambda sc: sc.name)
def test_the_reference_from_the_phases_constant_record_is_the_field_by_field_reference(sc):
    cfg = effective_config(load_config(), sc)
    mis = Mission(sc, cfg.mission, cfg.vehicle.tool_offset_m)
    Ts = 1.0 / cfg.controller.rate_hz
    n = int(round(sc.duration_s / Ts))
    want, rows = np.zeros(n, REFERENCE), np.zeros(n, REFERENCE)
    got = np.zeros(n, REFERENCE)
    for k in range(n):
        i = _field_by_field(mis, k * Ts, want[k])
        got[k] = mis.reference(k * Ts)          # into the mission's own record (a 0-d array)
        assert mis.phase == i
        mis.reference(k * Ts, rows[k])          # into a row (numpy.void)
    assert got.tobytes() == want.tobytes()
    assert rows.tobytes() == want.tobytes()
