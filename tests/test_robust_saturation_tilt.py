"""The saturation tilt (tracking.saturation_tilt_*): when the rotors bottom
out, the command frame gives attitude for force.  Judged from the plant's
truth: its energies (passivity) and contact force.  The lighter fault-matrix
corner it exists for is in tests/test_robust_matrix.py."""
import numpy as np

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.sweep.verdict import judge


def _paper_sim(*sets):
    res = run_inproc(load_config(sets=list(sets)), load_scenario("paper-sim"))
    return res, judge(res)


def test_the_saturation_tilt_is_booked_by_the_tank_as_a_command_frame_move():
    """paper-sim's sinusoid (10 N +- its amplitude, noise-free, 1 mJ
    tolerance) bottoms a rotor out at its peaks, so the tilt acts.  Its
    moves go through the tank like every command-frame move: the truth's
    largest generation over any interval stays what it is without the tilt
    (0.03 mJ).  With the moves not booked it rises (measured 0.20 mJ): the
    tilt would inject energy behind the tank's back."""
    res, v = _paper_sim()
    _, v_off = _paper_sim("tracking.saturation_tilt_max_deg=0")
    assert v["passive"] and v_off["passive"]
    assert v["max_generation_J"] <= v_off["max_generation_J"] + 2e-5, (v["max_generation_J"], v_off["max_generation_J"])
    assert np.abs(res.record.out["tank"]["reference_move_J"][:res.record.n]).sum() > 1e-4   # the tilt moved C
    _, v_unbooked = _paper_sim("tank.reference_moves_through_tank=false")
    assert v_unbooked["max_generation_J"] > v["max_generation_J"] + 1e-4, (v_unbooked["max_generation_J"], v["max_generation_J"])


def test_the_saturation_tilt_leaves_a_flight_whose_rotors_have_room_bit_identical():
    """paper-experiment never scales its tracking wrench down: with the
    tilt on or off the wall's true force is the same to the last bit."""
    cfg_on, cfg_off = load_config(), load_config(sets=["tracking.saturation_tilt_max_deg=0"])
    a = run_inproc(cfg_on, load_scenario("paper-experiment")).record
    b = run_inproc(cfg_off, load_scenario("paper-experiment")).record
    assert a.n == b.n
    assert np.array_equal(a.truth["contact"]["normal_force_N"][:a.n], b.truth["contact"]["normal_force_N"][:b.n])
    assert np.array_equal(a.truth["state"]["q"][:a.n], b.truth["state"]["q"][:b.n])
