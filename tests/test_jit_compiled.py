"""The per-period kernels called without numba's dispatch (``_jit.compiled``)
compute what the dispatcher computes, and a caller that hands a record of
another dtype object than the one bound still gets the dispatcher's answer."""
from __future__ import annotations

import numpy as np
import pytest

from offboard import _jit
from offboard.config import load_config
from offboard.control.controller import Controller
from offboard.control.records import MEASURED, OUTPUTS, new
from offboard.geometry import rot_to_quat, so3_exp
from offboard.mavlink import frames
from offboard.mission import Mission, load_scenario
from offboard.safety import LossOfControl


def _state(seed: int):
    rng = np.random.default_rng(seed)
    x = new(MEASURED)
    x["position"] = rng.normal(0, 0.5, 3) + [0.0, 0.0, -1.5]
    x["q"] = rot_to_quat(so3_exp(rng.normal(0, 0.3, 3)))
    x["velocity"] = rng.normal(0, 0.3, 3)
    x["angular_velocity"] = rng.normal(0, 0.3, 3)
    return x


def test_a_compiled_frame_packer_writes_the_dispatchers_bytes():
    buf_a, buf_b, work = frames.frame_buffer(), frames.frame_buffer(), frames.scratch()
    cmd = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    fast = _jit.compiled(frames.pack_actuator, buf_a, work, 0, 1, 1, 7, cmd, 0, 1, 1)
    for k, tu in enumerate((1, 12_345, 2 ** 40 + 3)):
        n_a = fast(buf_a, work, k, 255, 190, tu, cmd * k / 3, 0, 1, 1)
        n_b = frames.pack_actuator(buf_b, work, k, 255, 190, tu, cmd * k / 3, 0, 1, 1)
        assert n_a == n_b and bytes(buf_a[:n_a]) == bytes(buf_b[:n_b])


def test_something_that_is_no_kernel_is_handed_back_as_it_is():
    def plain(a, b):
        return a + b
    assert _jit.compiled(plain, 1, 2) is plain


def test_the_bound_controller_step_flies_as_the_dispatched_one():
    cfg = load_config()
    ref = Mission(load_scenario("paper-sim")).reference(1.0).copy()
    bound, dispatched = Controller(cfg), Controller(cfg)
    equal_dtype = MEASURED.newbyteorder("=")           # equal to MEASURED, not the same object
    assert equal_dtype == MEASURED and equal_dtype is not MEASURED
    outs_a, outs_b = new(OUTPUTS, 40), new(OUTPUTS, 40)
    for k in range(40):
        x = _state(k)
        outs_a[k] = bound.step(x, ref)
        y = np.zeros((), equal_dtype)
        y[...] = x
        outs_b[k] = dispatched.step(y, ref)          # numba's dispatch, every step
    assert bound._step is not None and dispatched._step is None
    assert outs_a.tobytes() == outs_b.tobytes()


def test_the_bound_loss_of_control_check_says_what_the_dispatched_one_says():
    cfg = load_config()
    sc = load_scenario("paper-sim")
    a, b = LossOfControl(cfg.safety, sc, 1 / 250), LossOfControl(cfg.safety, sc, 1 / 250)
    equal_dtype = MEASURED.newbyteorder("=")
    said_a, said_b = [], []
    for k in range(60):
        x = _state(100 + k)
        x["q"] = rot_to_quat(so3_exp(np.array([0.0, 0.03 * k, 0.0])))        # tilts on, past the limit
        y = np.zeros((), equal_dtype)
        y[...] = x
        said_a.append(a.check(x, 0.0))
        said_b.append(b.check(y, 0.0))
    assert said_a == said_b and any(said_a) and not said_a[0]


def test_a_record_of_another_type_goes_to_numbas_typing_never_to_the_bound_code():
    ctl = Controller(load_config())
    ref = Mission(load_scenario("paper-sim")).reference(1.0).copy()
    ctl.step(_state(0), ref)
    assert ctl._step is not None                     # bound at the first step
    before = ctl.out.tobytes()
    # as many bytes as a MEASURED record, other fields: numba's own unboxing
    # checks only the itemsize and the dimensions, so only the guard stops it
    other = np.zeros((), np.dtype([("other", "f8", (MEASURED.itemsize // 8,))]))
    assert other.dtype.itemsize == MEASURED.itemsize
    other["other"][3] = 1.0
    with pytest.raises(Exception):     # numba's typing finds no MEASURED field in it (bound code would read the bytes)
        ctl.step(other, ref)
    assert ctl.out.tobytes() == before
