"""Fused-state error model: what an EKF (IMU fused with motion capture)
hands the offboard computer.  Errors are first-order Gauss-Markov processes
(a fused estimate is filtered, not white), plus a constant position bias and
a latency (the state the controller reads is ``latency_s`` old).

Latency is honest: the sensor says how old the sample it emits is
(``sample_age``, whole periods), so a front end stamps the state with the time
of the sample it describes (PX4's ODOMETRY ``time_usec`` and VehicleOdometry
``timestamp_sample`` are the estimate's sample time), never with the time it is
sent.  A latency fault (``latency_growth_s_per_s`` from
``latency_growth_start_s``, at most ``latency_growth_max_s``) makes the
pipeline's delay grow in flight; the emitted sample index never goes back, so
while the delay grows some periods have no fresh sample (``fresh`` = 0) -- a
PX4 stream then sends nothing, as it sends only updated estimates.

One kernel (``sensor_sample``) serves the Python facade used by the MAVLink
plant and the fused in-process loop, so both see the same sequence.
"""
from __future__ import annotations

import math

import numpy as np

from offboard._jit import njit
from offboard.geometry import rot_times_exp, rot_to_quat

# parameter vector
SP_A = 0          # Gauss-Markov pole exp(-dt / T_c)
SP_B = 1          # its noise gain sqrt(1 - a^2)
SP_SIG = 2        # 12: std of pos, vel, att, gyro errors
SP_BIAS = 14      # 3: position bias
SP_ON = 17        # errors on
SP_NDELAY = 18    # latency in samples
SP_EVERY = 19     # a fresh estimate every this many samples (the stream rate)
SP_GROW = 20      # latency growth, periods per period (the fault)
SP_GROW_AT = 21   # the growth starts at this call
SP_GROW_MAX = 22  # at most this many extra periods
SP_SIZE = 23
# state vector: err (12), samples seen, calls, last output (13), emitted index, its age, fresh,
# ring buffer of (n_delay + growth + 1) x 13
SS_ERR = 0
SS_COUNT = 12
SS_CALLS = 13
SS_LAST = 14
SS_IDX = 27       # index of the sample emitted last (negative: before the first, the start state)
SS_AGE = 28       # its age when emitted, periods
SS_FRESH = 29     # 1: the emitted sample is newer than the one before
SS_RING = 30


def sensor_params(cfg, rate_hz: float) -> np.ndarray:
    dt = 1.0 / rate_hz
    p = np.zeros(SP_SIZE)
    p[SP_A] = math.exp(-dt / cfg.correlation_time_s)
    p[SP_B] = math.sqrt(1.0 - p[SP_A] ** 2)
    p[SP_SIG:SP_SIG + 12] = np.repeat([cfg.pos_noise_m, cfg.vel_noise_m_s, cfg.att_noise_rad, cfg.gyro_noise_rad_s], 3)
    p[SP_BIAS:SP_BIAS + 3] = cfg.pos_bias_m
    p[SP_ON] = 1.0 if cfg.enabled else 0.0
    p[SP_NDELAY] = int(round(cfg.latency_s / dt))
    p[SP_EVERY] = max(1, int(round(rate_hz / cfg.rate_hz))) if cfg.rate_hz > 0 else 1
    p[SP_GROW] = float(getattr(cfg, "latency_growth_s_per_s", 0.0))
    p[SP_GROW_AT] = float(getattr(cfg, "latency_growth_start_s", 0.0)) * rate_hz
    p[SP_GROW_MAX] = int(round(float(getattr(cfg, "latency_growth_max_s", 0.0)) / dt)) if p[SP_GROW] > 0 else 0
    return p


def sensor_state(params: np.ndarray) -> np.ndarray:
    ss = np.zeros(SS_RING + (int(params[SP_NDELAY]) + int(params[SP_GROW_MAX]) + 1) * 13)
    ss[SS_IDX] = -1e18
    return ss


def sample_age(ss) -> int:
    """Age (whole periods) of the sample emitted last."""
    return int(ss[SS_AGE])


def sample_fresh(ss) -> bool:
    """The sample emitted last is newer than the one before it."""
    return ss[SS_FRESH] > 0.5


@njit
def sensor_sample(ss, sp, noise, pos, vel, R, omega, out):
    """Fill out (13: pos, quat, vel, omega) with the state the controller reads
    now; ``noise`` holds 12 standard normal draws (used only when on).  Between
    two fresh estimates of a slower stream the last one is held."""
    calls = int(ss[SS_CALLS])
    ss[SS_CALLS] = calls + 1
    x = np.empty(13)
    if calls % int(sp[SP_EVERY]) != 0:
        x[:] = ss[SS_LAST:SS_LAST + 13]
        _delay(ss, sp, x, out)
        return
    Rm = np.empty((3, 3))
    if sp[SP_ON] > 0.5:
        for i in range(12):
            ss[SS_ERR + i] = sp[SP_A] * ss[SS_ERR + i] + sp[SP_B] * sp[SP_SIG + i] * noise[i]
        # R exp(e^): small attitude error in the body frame
        rot_times_exp(R, ss[SS_ERR + 6:SS_ERR + 9], Rm)
        for i in range(3):
            x[i] = pos[i] + ss[SS_ERR + i] + sp[SP_BIAS + i]
            x[7 + i] = vel[i] + ss[SS_ERR + 3 + i]
            x[10 + i] = omega[i] + ss[SS_ERR + 9 + i]
    else:
        for i in range(3):
            for j in range(3):
                Rm[i, j] = R[i, j]
            x[i] = pos[i]
            x[7 + i] = vel[i]
            x[10 + i] = omega[i]
    x[3:7] = rot_to_quat(Rm)
    ss[SS_LAST:SS_LAST + 13] = x
    _delay(ss, sp, x, out)


@njit
def _delay(ss, sp, x, out):
    """Ring buffer: emit the sample nd periods old (the oldest at start-up:
    the vehicle is at rest before its first sample, so that one describes the
    earlier times too); nd grows with the latency fault, the emitted index
    never goes back."""
    nd = int(sp[SP_NDELAY])
    k = int(ss[SS_COUNT])
    ss[SS_COUNT] = k + 1
    if sp[SP_GROW] > 0.0 and k > sp[SP_GROW_AT]:
        extra = int(sp[SP_GROW] * (k - sp[SP_GROW_AT]))
        nd += min(extra, int(sp[SP_GROW_MAX]))
    idx = k - nd
    if idx <= ss[SS_IDX]:
        idx = int(ss[SS_IDX])
        ss[SS_FRESH] = 0.0
    else:
        ss[SS_FRESH] = 1.0
    ss[SS_IDX] = idx
    ss[SS_AGE] = k - idx
    size = int(sp[SP_NDELAY]) + int(sp[SP_GROW_MAX]) + 1
    if size == 1:
        out[:] = x
        return
    slot = k % size
    ss[SS_RING + 13 * slot:SS_RING + 13 * slot + 13] = x
    old = idx % size if idx >= 0 else 0
    out[:] = ss[SS_RING + 13 * old:SS_RING + 13 * old + 13]


_NOISE_BLOCK = 256       # sensor samples' noise drawn at once


class FusedStateSensor:
    def __init__(self, cfg, rate_hz: float, seed: int):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.params = sensor_params(cfg, rate_hz)
        self.state = sensor_state(self.params)
        self._zeros = np.zeros(12)
        self._block = np.empty((0, 12))
        self._next = 0

    def noise(self) -> np.ndarray:
        """The next sample's 12 standard normals (zeros with the noise off).
        The stream is drawn a block of rows at a time: numpy's generator fills
        an array value after value, so these are the numbers one draw of 12 per
        sample gives (the in-process loop draws the whole flight at once)."""
        if not self.cfg.enabled:
            return self._zeros
        i = self._next
        if i == self._block.shape[0]:
            self._block = self.rng.standard_normal((_NOISE_BLOCK, 12))
            i = 0
        self._next = i + 1
        return self._block[i]

    def measure(self, t: float, pos, vel, R, omega) -> np.ndarray:
        """13-vector state (pos, quat, vel, omega) as the controller gets it."""
        noise = self.noise()
        x = np.empty(13)
        sensor_sample(self.state, self.params, noise, np.asarray(pos, float), np.asarray(vel, float),
                      np.ascontiguousarray(R, dtype=float), np.asarray(omega, float), x)
        return x

    @property
    def current(self) -> np.ndarray:
        """The newest estimate, undelayed (13-vector): what the autopilot's own
        loops fly on -- the latency is the way to the offboard computer."""
        return self.state[SS_LAST:SS_LAST + 13].copy()

    @property
    def age_periods(self) -> int:
        """Age of the state ``measure`` returned last, whole periods."""
        return sample_age(self.state)

    @property
    def fresh(self) -> bool:
        """``measure`` returned a newer sample than the call before."""
        return sample_fresh(self.state)
