"""Spatial spring, eqs. (12)-(14): closed forms of ERRATA, checked against the
energy's gradient on SE(3)."""
import numpy as np

from offboard import geometry as g
from offboard.control.spring import co_stiffness, spring_energy, spring_wrench

rng = np.random.default_rng(7)


def random_spd():
    A = rng.normal(size=(3, 3))
    return A @ A.T + 0.5 * np.eye(3)


def test_spring_wrench_is_minus_the_energy_gradient_on_random_poses_and_anisotropic_stiffness():
    for _ in range(30):
        Kt, KR = random_spd() * rng.uniform(1, 100), random_spd() * rng.uniform(0.1, 10)
        Go = co_stiffness(KR)
        R = g.so3_exp(rng.normal(size=3) * 1.2)
        xi = rng.normal(size=3)
        W = spring_wrench(R, xi, Kt, Go)
        for j in range(6):
            T = np.zeros(6); T[j] = 1.0
            h = 1e-6
            Rp, pp = g.se3_exp(h * T)
            Rm, pm = g.se3_exp(-h * T)
            # H(t) = H_E^C exp(t T^): body twist of E relative to C, in E (ERRATA)
            ep = spring_energy(R @ Rp, xi + R @ pp, Kt, Go)
            em = spring_energy(R @ Rm, xi + R @ pm, Kt, Go)
            dH = (ep - em) / (2 * h)
            scale = max(1.0, np.abs(W).max())
            assert abs(dH + W[j]) / scale < 1e-6


def test_stiffness_at_identity_pose_is_diag_KR_Kt():
    Kt, KR = random_spd() * 20, random_spd() * 3
    Go = co_stiffness(KR)
    K = np.zeros((6, 6))
    h = 1e-6
    for j in range(6):
        T = np.zeros(6); T[j] = h
        R, p = g.se3_exp(T)
        Wp = spring_wrench(R, p, Kt, Go)
        R, p = g.se3_exp(-T)
        Wm = spring_wrench(R, p, Kt, Go)
        K[:, j] = -(Wp - Wm) / (2 * h)
    expected = np.zeros((6, 6)); expected[:3, :3] = KR; expected[3:, 3:] = Kt
    assert np.allclose(K, expected, atol=1e-5)


def test_co_stiffness_inverse_is_trace_minus_G():
    K = random_spd()
    G = co_stiffness(K)
    assert np.allclose(np.trace(G) * np.eye(3) - G, K)


def test_rotational_energy_matches_axis_angle_closed_form():
    KR = random_spd()
    Go = co_stiffness(KR)
    n = rng.normal(size=3); n /= np.linalg.norm(n)
    th = 0.8
    R = g.so3_exp(th * n)
    e = spring_energy(R, np.zeros(3), np.eye(3), Go)
    assert np.isclose(e, (1 - np.cos(th)) * n @ KR @ n)
