import numpy as np
import pytest

from offboard import geometry as g

rng = np.random.default_rng(1)


def random_rot():
    return g.so3_exp(rng.normal(size=3) * 1.5)


def test_hat_vee_are_inverse_and_hat_is_the_cross_product():
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        assert np.allclose(g.vee(g.hat(a)), a)
        assert np.allclose(g.hat(a) @ b, np.cross(a, b))


def test_so3_exp_log_round_trip_including_near_pi():
    for th in [1e-9, 1e-4, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-6]:
        n = rng.normal(size=3)
        w = th * n / np.linalg.norm(n)
        R = g.so3_exp(w)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.allclose(g.so3_exp(g.so3_log(R)), R, atol=1e-8)


def test_se3_exp_log_round_trip():
    for _ in range(20):
        T = rng.normal(size=6)
        R, p = g.se3_exp(T)
        T2 = g.se3_log(R, p)
        R2, p2 = g.se3_exp(T2)
        assert np.allclose(R2, R, atol=1e-10) and np.allclose(p2, p, atol=1e-10)


def test_adjoint_maps_twists_like_conjugation():
    # Ad_H T  == vee(H T^ H^-1)
    for _ in range(10):
        R, p = random_rot(), rng.normal(size=3)
        T = rng.normal(size=6)
        H = np.eye(4); H[:3, :3] = R; H[:3, 3] = p
        Th = np.zeros((4, 4)); Th[:3, :3] = g.hat(T[:3]); Th[:3, 3] = T[3:]
        C = H @ Th @ np.linalg.inv(H)
        expected = np.r_[g.vee(C[:3, :3]), C[:3, 3]]
        assert np.allclose(g.adjoint(R, p) @ T, expected)


def test_quaternion_rotation_round_trip_and_non_unit_input_is_normalised():
    for _ in range(50):
        R = random_rot()
        q = g.rot_to_quat(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        assert np.allclose(g.quat_to_rot(q), R, atol=1e-12)
        assert np.allclose(g.quat_to_rot(3.7 * q), R, atol=1e-12)


@pytest.mark.parametrize("q", [[0, 0, 0, 0], [np.nan, 0, 0, 1], [np.inf, 0, 0, 0]])
def test_degenerate_quaternions_are_rejected_by_the_validity_check(q):
    assert not g.quat_is_valid(q)
    assert np.allclose(g.quat_to_rot(np.asarray(q, float)), np.eye(3))


def test_quaternion_validity_tolerates_float32_rounding_only():
    q = g.rot_to_quat(random_rot()).astype(np.float32)
    assert g.quat_is_valid(q)
    assert not g.quat_is_valid(q * 1.2)
