"""The plant's rigid body on SE(3), eqs. (4)-(5), RKMK4 integrator."""
import numpy as np

from offboard.config import Config
from sitl.physics.vehicle import Plant


def free_body(omega):
    c = Config()
    pl = Plant(c.vehicle, c.sim, np.zeros((0, 14)))
    pl.q[1] = 0.0          # no gravity
    pl.reset(np.array([0.0, 0.0, -100.0]), np.eye(3), vel=np.array([0.3, -0.2, 0.1]),
             omega=np.asarray(omega, float), rotors_spinning=False)
    return pl


def test_torque_free_body_conserves_energy_and_angular_momentum_over_10_s():
    pl = free_body([1.0, 0.5, 2.0])   # tumbling about all axes, near the unstable middle axis too
    L = lambda: pl.R @ (pl.J @ pl.omega)  # noqa: E731
    E0, L0 = pl.kinetic_energy(), L()
    for _ in range(10):
        pl.advance(np.zeros(6), 1.0)
    assert abs(pl.kinetic_energy() - E0) / E0 < 1e-9
    assert np.linalg.norm(L() - L0) / np.linalg.norm(L0) < 1e-9
    assert np.abs(pl.R.T @ pl.R - np.eye(3)).max() < 1e-12


def test_free_body_translates_at_constant_velocity():
    pl = free_body([0.0, 0.0, 0.0])
    p0 = pl.pos.copy()
    pl.advance(np.zeros(6), 2.0)
    assert np.allclose(pl.pos - p0, 2.0 * np.array([0.3, -0.2, 0.1]), atol=1e-12)


def test_hover_thrust_holds_the_vehicle_still():
    c = Config()
    pl = Plant(c.vehicle, c.sim, np.zeros((0, 14)))
    pl.reset(np.array([0.0, 0.0, -1.0]), np.eye(3))
    for _ in range(100):
        pl.advance(pl.hover_thrust(), 0.01)
    assert np.allclose(pl.pos, [0, 0, -1.0], atol=1e-9)


def test_vehicle_on_the_ground_rests_on_its_feet_with_rotors_stopped():
    c = Config()
    pl = Plant(c.vehicle, c.sim, np.zeros((0, 14)))
    pl.reset(np.array([0.0, 0.0, -0.12]), np.eye(3), rotors_spinning=False)
    for _ in range(300):
        pl.advance(np.zeros(6), 0.01)
    assert pl.on_ground
    assert abs(pl.pos[2] - (-0.12)) < 0.01 and np.linalg.norm(pl.vel) < 1e-3


def test_rotor_thrust_follows_a_first_order_lag_with_the_configured_time_constant():
    c = Config()
    pl = Plant(c.vehicle, c.sim, np.zeros((0, 14)))
    pl.reset(np.array([0.0, 0.0, -50.0]), np.eye(3), rotors_spinning=False)
    tau = c.vehicle.motor_time_constant_s
    pl.advance(np.full(6, 10.0), tau)
    assert np.allclose(pl.rotor_thrust, 10.0 * (1 - np.exp(-1)), rtol=1e-9)


def test_wall_contact_reports_normal_force_and_environment_power():
    from offboard.mission import load_scenario
    from sitl.world import walls_array
    c = Config()
    sc = load_scenario("paper-sim")
    pl = Plant(c.vehicle, c.sim, walls_array(sc))
    # tool tip 1 cm into the 1000 N/m wall, moving into it at 0.1 m/s
    pl.reset(np.array([0.41, 0.0, -1.5]), np.eye(3), vel=np.array([0.1, 0.0, 0.0]))
    pl.advance(pl.hover_thrust(), 0.001)
    from sitl.physics.vehicle import T_FN, T_PENV
    fn = pl.truth[T_FN]
    assert 9.0 < fn < 12.5           # k d + c d_dot ~ 10 + 0.5 N
    assert pl.truth[T_PENV] < 0       # the vehicle pushes energy into the wall


def test_fused_state_sensor_holds_samples_of_a_slower_stream_and_delays_by_its_latency():
    import dataclasses
    from sitl.physics.sensors import FusedStateSensor
    cfg = dataclasses.replace(Config().sensor, rate_hz=50.0, latency_s=0.008)
    s = FusedStateSensor(cfg, rate_hz=250.0, seed=0)
    out = [s.measure(0, np.array([k * 1.0, 0, 0]), np.zeros(3), np.eye(3), np.zeros(3))[0] for k in range(12)]
    # a fresh estimate every 5 control periods (50 Hz), arriving 2 periods (8 ms) late
    assert out == [0.0] * 7 + [5.0] * 5
