"""Interaction wrench observer, eqs. (24)-(26) with the ERRATA sign."""
import math

import numpy as np

from offboard.control.observer import observer_port_input, observer_step


def run_step_response(Ko_val, Ts, W_int, f, m=1.6, t_end=1.0):
    """Body under a constant control force f and a step interaction W_int at t=0;
    the observer is fed the exact sampled momentum."""
    Ko = np.full(6, Ko_val)
    P_hat = np.zeros(6)
    P_prev = np.zeros(6)
    est = []
    n = int(round(t_end / Ts))
    for k in range(1, n + 1):
        P = (f - W_int) * k * Ts           # dP/dt = f - W_int (eq. 23, no drift at rest)
        om2 = observer_port_input(P_hat, P_prev, P, f, Ko, Ts)
        P_hat = observer_step(P_hat, om2, Ko, Ts)
        est.append(Ko * (P_hat - P))
        P_prev = P
    return np.arange(1, n + 1) * Ts, np.array(est)


def test_observer_estimate_converges_to_the_wrench_applied_on_the_environment():
    W = np.array([0.1, -0.2, 0.05, 10.0, -3.0, 2.0])
    t, est = run_step_response(30.0, 0.004, W, f=np.array([0, 0, 0, 1.0, 0, 0]))
    assert np.allclose(est[-1], W, rtol=1e-6)


def test_observer_step_response_has_time_constant_one_over_Ko():
    for Ko, Ts in [(10.0, 0.004), (30.0, 0.01), (5.0, 0.001)]:
        W = np.zeros(6); W[3] = 10.0
        t, est = run_step_response(Ko, Ts, W, f=np.zeros(6), t_end=5.0 / Ko)
        y = est[:, 3] / 10.0
        # time to 1 - 1/e, interpolated between samples
        i = int(np.argmax(y >= 1 - math.exp(-1)))
        t63 = t[i - 1] + (1 - math.exp(-1) - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1])
        assert abs(t63 - 1.0 / Ko) / (1.0 / Ko) < 0.02, (Ko, Ts, t63)


def test_cutting_the_observer_port_makes_a_phantom_force_of_Ko_P():
    """ERRATA: with omega_2 = 0 (tank empty, paper topology) P_hat decays and
    the estimate runs to -K_o P."""
    Ko = np.full(6, 20.0)
    P = np.array([0, 0, 0, 1.6 * 0.5, 0, 0])      # 0.5 m/s of momentum
    P_hat = P.copy()
    for _ in range(1000):
        P_hat = observer_step(P_hat, np.zeros(6), Ko, 0.004)
    assert np.allclose(Ko * (P_hat - P), -Ko * P, atol=1e-6)
