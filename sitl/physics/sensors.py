"""Fused-state error model: what an EKF (IMU fused with motion capture)
hands the offboard computer.  Errors are first-order Gauss-Markov processes
(a fused estimate is filtered, not white), plus a constant position bias and
a latency (the state the controller reads is ``latency_s`` old).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from offboard.geometry import rot_to_quat, so3_exp


class FusedStateSensor:
    def __init__(self, cfg, rate_hz: float, seed: int):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.dt = 1.0 / rate_hz
        self.a = math.exp(-self.dt / cfg.correlation_time_s)
        self.b = math.sqrt(1.0 - self.a * self.a)
        self.err = np.zeros(12)  # pos, vel, att, gyro
        self.sig = np.repeat([cfg.pos_noise_m, cfg.vel_noise_m_s, cfg.att_noise_rad, cfg.gyro_noise_rad_s], 3)
        self.bias = np.asarray(cfg.pos_bias_m, float)
        self.delay = deque()
        self.n_delay = int(round(cfg.latency_s / self.dt))

    def measure(self, t: float, pos, vel, R, omega) -> np.ndarray:
        """13-vector state (pos, quat, vel, omega) as the controller gets it."""
        x = np.empty(13)
        if self.cfg.enabled:
            self.err = self.a * self.err + self.b * self.sig * self.rng.standard_normal(12)
            x[0:3] = pos + self.err[0:3] + self.bias
            x[3:7] = rot_to_quat(R @ so3_exp(self.err[6:9]))
            x[7:10] = vel + self.err[3:6]
            x[10:13] = omega + self.err[9:12]
        else:
            x[0:3] = pos
            x[3:7] = rot_to_quat(np.ascontiguousarray(R))
            x[7:10] = vel
            x[10:13] = omega
        if self.n_delay == 0:
            return x
        self.delay.append(x)
        if len(self.delay) > self.n_delay:
            return self.delay.popleft()
        return self.delay[0]
