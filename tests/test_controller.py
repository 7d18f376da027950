"""Controller-level behaviours that do not need the plant."""
import numpy as np

from offboard.config import load_config
from offboard.control.controller import Controller
from offboard.control.records import MEASURED, new, wrench6
from offboard.geometry import rot_to_quat, so3_exp
from offboard.mission import Mission, load_scenario


def state(p, R, v, w):
    x = new(MEASURED)
    x["position"], x["q"], x["velocity"], x["angular_velocity"] = p, rot_to_quat(R), v, w
    return x


def test_known_state_latency_is_predicted_away_for_a_constant_twist():
    ref = Mission(load_scenario("paper-sim")).reference(1.0).copy()
    d = 0.01
    v, w = np.array([0.3, -0.1, 0.05]), np.array([0.2, -0.4, 0.1])
    R_old, p_old = so3_exp(np.array([0.05, -0.3, 0.1])), np.array([0.2, 0.0, -1.5])
    R_now, p_now = R_old @ so3_exp(w * d), p_old + v * d
    late = Controller(load_config(sets=[f"controller.state_latency_s={d}"]))
    exact = Controller(load_config())
    a = late.step(state(p_old, R_old, v, w), ref).copy()
    b = exact.step(state(p_now, R_now, v, w), ref).copy()
    for name in ("spring", "damper"):
        assert np.allclose(wrench6(a["wrench"][name]), wrench6(b["wrench"][name]), atol=1e-9)
