"""A record with any non-finite float is told as such, whichever path
``all_finite`` takes (an all-float64 record is read as one float vector):
the app's preflight refuses a non-finite estimate with it, the sweep's and
the harness's verdicts call a non-finite truth a loss of control."""
import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.records import MEASURED, OUTPUTS, REFERENCE, STATE, all_finite
from offboard.mission import load_scenario
from sitl.verdict import truth_loss_of_control
from sitl.world import TRUTH


def _float_slots(dt):
    """Byte offsets of every float64 of a dtype (nested fields, sub-arrays)."""
    out = []

    def walk(d, base):
        if d.names is None:
            if d.base.kind == "f" and d.base.itemsize == 8:
                n = int(np.prod(d.shape)) if d.shape else 1
                out.extend(base + 8 * i for i in range(n))
            return
        for name in d.names:
            sub, off = d.fields[name][:2]
            walk(sub, base + off)
    walk(dt, 0)
    return out


@pytest.mark.parametrize("dt", [MEASURED, REFERENCE, OUTPUTS, STATE, TRUTH], ids=lambda d: str(len(d.names)))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_every_float_of_a_record_is_checked(dt, bad):
    rows = np.zeros(3, dt)
    assert all_finite(rows) and all_finite(rows[1:]) and all_finite(rows[0, ...])
    raw = rows.view(np.uint8).reshape(3, dt.itemsize)
    for off in _float_slots(dt):
        raw[1, off:off + 8] = np.frombuffer(np.float64(bad).tobytes(), np.uint8)
        assert not all_finite(rows), off
        assert not all_finite(rows[1, ...]), off          # the 0-d record the app checks
        assert all_finite(rows[2:]), off                  # a slice without the bad row
        raw[1, off:off + 8] = 0


def test_a_non_finite_true_state_is_a_loss_of_control_at_its_row():
    cfg, sc = load_config(), load_scenario("paper-sim")
    truth = np.zeros(50, TRUTH)
    truth["state"]["q"][:, 0] = 1.0
    truth["state"]["position"][:, 2] = -1.5
    t = np.arange(50) * 0.004
    assert truth_loss_of_control(cfg, sc, t, truth) == (-1, "")
    truth["state"]["velocity"][37, 1] = np.nan
    k, why = truth_loss_of_control(cfg, sc, t, truth)
    assert k == 37 and "not finite" in why
