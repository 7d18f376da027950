"""Tilted-hexarotor allocation, eq. (3), and the constrained allocator."""
import math

import numpy as np
import pytest

from offboard.airframe import Airframe, command_to_thrust, thrust_to_command
from offboard.config import Config


@pytest.fixture
def af():
    v, c = Config().vehicle, Config().controller
    return Airframe.from_params(v.tilt_deg, v.arm_length_m, v.drag_ratio_m, v.spin,
                                v.rotor_max_thrust_N, v.thrust_curve_k, c.allocation_weights)


MG = 1.6 * 9.81
HOVER = np.array([0, 0, 0, 0, 0, -MG])   # FRD: thrust up is -z


def test_hover_needs_mg_over_6cos47_per_rotor(af):
    lam, mask = af.allocate(HOVER)
    assert mask == 0
    assert np.allclose(lam, MG / (6 * math.cos(math.radians(47))), rtol=1e-12)
    assert np.isclose(lam[0], 3.836, atol=1e-3)


def lateral_limit(af, ang):
    d = np.array([math.cos(ang), math.sin(ang), 0.0])
    base = af.M_inv @ HOVER
    per = af.M_inv @ np.r_[0, 0, 0, d]
    return min(-base[i] / per[i] for i in range(6) if per[i] < 0)


def test_lateral_force_at_level_attitude_cuts_rotors_at_8_42_N_worst_direction(af):
    lims = [lateral_limit(af, a) for a in np.linspace(0, 2 * np.pi, 721)]
    assert np.isclose(min(lims), 0.5 * MG * math.tan(math.radians(47)), atol=1e-3)
    assert np.isclose(min(lims), 8.416, atol=2e-3)
    assert np.isclose(lateral_limit(af, 0.0), 9.718, atol=2e-3)   # along an arm
    assert np.isclose(max(lims), 16.832, atol=2e-3)               # best directions


def test_pure_force_allocation_does_not_depend_on_arm_length_or_drag(af):
    other = Airframe.from_params(47, 0.5, 0.03, [1, -1, 1, -1, 1, -1], 16, 0.5, [1] * 6)
    W = np.array([0, 0, 0, 3.0, -2.0, -MG])
    assert np.allclose(af.M_inv @ W, other.M_inv @ W)


def test_infeasible_wrench_is_clamped_into_the_limits_keeping_torque_first(af):
    W = np.array([0.0, 0.0, 0.0, 15.0, 0.0, -MG])   # beyond the 9.7 N along the arm
    lam, mask = af.allocate(W)
    assert mask != 0
    assert lam.min() >= 0 and lam.max() <= 16
    real = af.M @ lam
    assert np.allclose(real[:3], 0, atol=1e-6)          # torque kept
    assert abs(real[5] + MG) < 0.5                      # weight nearly kept
    assert real[3] > 9.0                                # as much lateral force as possible


def test_saturation_mask_names_the_rotors_at_their_limit(af):
    lam, mask = af.allocate(np.array([0, 0, 0, 0, 0, -200.0]))
    assert mask == 0b111111 and np.allclose(lam, 16.0)


def test_thrust_curve_round_trips_and_clamps(af):
    lam = np.array([0.0, 1.0, 3.8, 8.0, 15.9, 16.0])
    cmd = np.empty(6); back = np.empty(6)
    thrust_to_command(lam, 16.0, 0.5, cmd)
    command_to_thrust(cmd, 16.0, 0.5, back)
    assert np.allclose(back, lam)
    command_to_thrust(np.array([np.nan, -1, 2, np.inf, 0.5, 1]), 16.0, 0.5, back)
    assert back[0] == 0 and back[1] == 0 and back[2] == 16.0 and back[3] == 0
