"""The true vehicle's faults (a scenario's [plant] table), judged from the
physics: what each rotor really delivers, the gravity torque of a CoM
offset, the drag law of the wind, energy bookkeeping with the faults on."""
import math

import numpy as np
import pytest

from offboard.config import Config, ConfigError, PlantConfig, build
from sitl.physics.vehicle import (Q_COM, Q_G, T_FAIR, T_KROT, X_EENV, Plant, gust_table,
                                  kinetic_energy)


def plant(**faults) -> Plant:
    c = Config()
    return Plant(build(PlantConfig, faults), c.sim, np.zeros((0, 14)))


def aloft(pl, **kw):
    pl.reset(np.array([0.0, 0.0, -50.0]), np.eye(3), **kw)
    return pl


def test_weak_rotor_delivers_80_percent_of_its_commanded_thrust():
    pl = aloft(plant(weak_rotor=3, weak_rotor_factor=0.8), rotors_spinning=False)
    pl.advance(np.full(6, 5.0), 0.5)          # > 16 rotor time constants: settled
    assert np.allclose(pl.rotor_thrust, [5.0, 5.0, 4.0, 5.0, 5.0, 5.0], rtol=1e-6)


def test_rotor_spread_scales_each_rotor_and_its_drag_torque_together():
    k = [0.9, 1.1, 1.0, 0.95, 1.05, 1.0]
    pl = aloft(plant(rotor_thrust_factors=k), rotors_spinning=False)
    pl.advance(np.full(6, 5.0), 0.5)
    assert np.allclose(pl.rotor_thrust, 5.0 * np.array(k), rtol=1e-6)
    # the wrench of the rotors is M (k * command): thrust and drag torque alike
    assert np.allclose(pl.truth[T_KROT:T_KROT + 6], k)


def test_battery_sag_lowers_thrust_per_command_linearly_over_the_flight():
    pl = aloft(plant(battery_sag_per_min=0.1), rotors_spinning=False)
    pl.advance(np.full(6, 5.0), 30.0)         # half a minute: 5 % down
    assert np.allclose(pl.rotor_thrust, 5.0 * 0.95, rtol=1e-4)
    assert np.allclose(pl.thrust_factors(), 0.95)


def test_com_offset_produces_the_gravity_torque_about_the_geometric_centre():
    c = np.array([0.02, -0.01, 0.0])
    pl = aloft(plant(com_offset_m=list(c)), rotors_spinning=False)
    # rotors giving exactly the fault-free hover wrench (no torque about O)
    f = np.linalg.solve(pl.M, np.r_[0.0, 0.0, 0.0, 0.0, 0.0, -pl.mass * 9.81])
    pl.ps[18:24] = f
    h = 1e-4
    pl.advance(f, h)
    tau = np.cross(c, pl.mass * 9.81 * np.array([0.0, 0.0, 1.0]))   # c x m g R^T e3, level
    expected = np.linalg.solve(pl.J, tau) * h
    assert np.allclose(pl.omega, expected, rtol=1e-3, atol=1e-12)
    assert abs(tau[0]) > 0.1 and abs(tau[1]) > 0.2     # a 2 cm offset: ~0.3 N m


def test_hover_thrust_with_every_fault_holds_the_vehicle_still():
    pl = aloft(plant(com_offset_m=[0.02, 0.01, 0.01], rotor_thrust_factors=[0.9, 1.1, 1.0, 0.95, 1.05, 1.0],
                     weak_rotor=2, weak_rotor_factor=0.8))
    for _ in range(100):
        pl.advance(pl.hover_thrust(), 0.01)
    assert np.allclose(pl.pos, [0, 0, -50.0], atol=1e-8)
    assert np.linalg.norm(pl.omega) < 1e-9


def test_falling_tumbling_body_with_com_offset_conserves_its_true_energy():
    """Rotors off, no air: KE (about the true CoM) + potential of the CoM is
    constant, and the environment's account holds exactly the work of the
    offset's gravity torque about O."""
    c = np.array([0.03, -0.02, 0.015])
    pl = plant(com_offset_m=list(c))
    pl.reset(np.array([0.0, 0.0, -1000.0]), np.eye(3), vel=np.array([0.2, 0.0, -0.5]),
             omega=np.array([1.0, 0.7, 2.0]), rotors_spinning=False)
    g, m = pl.q[Q_G], pl.mass

    def energy():
        z_com = pl.pos[2] + (pl.R @ c)[2]
        return pl.kinetic_energy() - m * g * z_com

    E0, rc0 = energy(), (pl.R @ c)[2]
    for _ in range(20):
        pl.advance(np.zeros(6), 0.1)
    assert abs(energy() - E0) < 1e-7 * max(1.0, abs(E0))
    assert abs(pl.ps[X_EENV] - m * g * ((pl.R @ c)[2] - rc0)) < 1e-9
    assert abs(pl.kinetic_energy() - float(kinetic_energy(pl.ps, pl.q, pl.J))) == 0.0
    assert np.all(pl.q[Q_COM:Q_COM + 3] == c)


def test_steady_wind_pushes_with_the_quadratic_drag_law():
    pl = aloft(plant(wind_m_s=[4.0, -3.0, 0.0], drag_coefficient_N_s2_m2=0.05))
    pl.advance(pl.hover_thrust(), 0.001)
    u = np.array([4.0, -3.0, 0.0]) - pl.vel
    assert np.allclose(pl.truth[T_FAIR:T_FAIR + 3], 0.05 * np.linalg.norm(u) * u, rtol=1e-9)
    assert abs(np.linalg.norm(pl.truth[T_FAIR:T_FAIR + 3]) - 0.05 * 25.0) < 1e-3   # 1.25 N at 5 m/s
    # it accelerates the vehicle downwind at f / m
    assert np.allclose(pl.vel[:2] / 0.001, 0.05 * 5.0 * np.array([4.0, -3.0]) / pl.mass, rtol=1e-2)


def test_drag_in_still_air_takes_energy_out_of_a_moving_vehicle():
    pl = aloft(plant(drag_coefficient_N_s2_m2=0.05), vel=np.array([3.0, 0.0, 0.0]))
    pl.advance(pl.hover_thrust(), 1.0)
    assert 0.0 < pl.vel[0] < 3.0
    # the air's work is booked with the environment: KE lost = -E_env
    ke0 = 0.5 * pl.mass * 9.0
    assert pl.ps[X_EENV] < 0.0
    assert abs((pl.kinetic_energy() - ke0) - pl.ps[X_EENV]) < 1e-3 * ke0


def test_gusts_have_the_configured_spread_and_are_fixed_by_their_seed():
    std, period = 1.5, 4.0
    tab = gust_table(std, period, seed=3).reshape(3, -1, 3)
    t = np.linspace(0.0, 2000.0, 200001)
    u = np.array([np.sum(tab[a, :, 0, None] * np.sin(tab[a, :, 1, None] * t + tab[a, :, 2, None]), axis=0)
                  for a in range(3)])
    assert np.allclose(u.std(axis=1), std, rtol=0.05)
    assert np.isclose(2 * math.pi / tab[0, 0, 1], period)
    assert np.array_equal(gust_table(std, period, 3), gust_table(std, period, 3))
    assert not np.array_equal(gust_table(std, period, 3), gust_table(std, period, 4))
    # and the plant feels them: the drag force varies in time
    pl = aloft(plant(gust_std_m_s=std, gust_period_s=period, gust_seed=3, drag_coefficient_N_s2_m2=0.05))
    fs = []
    for _ in range(50):
        pl.advance(pl.hover_thrust(), 0.1)
        fs.append(pl.truth[T_FAIR:T_FAIR + 3].copy())
    assert np.std(np.array(fs)[:, 0]) > 0.02


def test_rotor_time_constant_error_reaches_the_plant_from_the_scenario():
    from offboard.mission import load_scenario
    from sitl.world import make_plant
    sc = load_scenario("paper-sim", ["scenario.plant.motor_time_constant_s=0.045",
                                     "scenario.plant.weak_rotor=2", "scenario.plant.weak_rotor_factor=0.8"])
    pl = make_plant(Config(), sc)
    assert pl.q[2] == 0.045 and pl.thrust_factors()[1] == pytest.approx(0.8)


@pytest.mark.parametrize("assignment, key", [
    ("scenario.plant.weak_rotor=7", "scenario.plant.weak_rotor"),
    ("scenario.plant.weak_rotor_factor=1.2", "scenario.plant.weak_rotor_factor"),
    ("scenario.plant.rotor_thrust_factors=[1.0, 1.0]", "scenario.plant.rotor_thrust_factors"),
    ("scenario.plant.wind_m_s=[3.0, 0.0, 0.0]", "scenario.plant.drag_coefficient_N_s2_m2"),
    ("scenario.plant.battery_sag_per_min=-0.1", "scenario.plant.battery_sag_per_min"),
    ("scenario.plant.com_offset=[0.0, 0.0, 0.0]", "scenario.plant.com_offset"),
])
def test_bad_plant_fault_keys_get_one_line_naming_the_key(assignment, key):
    from offboard.mission import load_scenario
    with pytest.raises(ConfigError) as e:
        load_scenario("paper-sim", [assignment])
    msg = str(e.value)
    assert msg.startswith(key) and "\n" not in msg


def test_rotor_fault_work_is_booked_with_the_environment():
    """What a weak rotor fails to deliver is outside the controller's model:
    its power M (lam - lam / k) . T is part of the environment's power, and
    its integral is E_fault."""
    from sitl.physics.vehicle import T_PENV, T_PFAULT, X_EFAULT
    pl = aloft(plant(weak_rotor=4, weak_rotor_factor=0.5), vel=np.array([0.0, 0.0, -1.0]))
    cmd = pl.hover_thrust() * 1.2            # climbing, speeding up
    lam = pl.rotor_thrust
    f_prev, e = None, 0.0
    for _ in range(200):
        pl.advance(cmd, 0.005)
        T = np.r_[pl.omega, pl.R.T @ pl.vel]
        k = pl.thrust_factors()
        expected = (pl.M @ (lam - lam / k)) @ T
        assert pl.truth[T_PFAULT] == pytest.approx(expected, rel=1e-9, abs=1e-12)
        if f_prev is not None:
            e += 0.5 * 0.005 * (f_prev + pl.truth[T_PFAULT])
        f_prev = pl.truth[T_PFAULT]
    # the weak rotor's missing thrust points down while the vehicle climbs:
    # the fault takes energy out
    assert pl.truth[T_PFAULT] < -0.5
    assert abs(pl.ps[X_EFAULT] - e) < 0.02 * abs(e)
    assert pl.truth[T_PENV] == pytest.approx(pl.truth[T_PFAULT], rel=1e-9)   # no contact, no air
