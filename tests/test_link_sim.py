"""``hexa sim`` over a real MAVLink link (UDP on loopback, a pseudo-terminal
serial pair) flies the very same flight as the in-process loop: in lockstep
the summary agrees with ``run_inproc`` to 1e-9."""
from __future__ import annotations

import math

import pytest

from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.linked import run_sim

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

# how the run went, not what was flown
NOT_THE_FLIGHT = {"transport", "wall_time_s", "real_time_factor", "setup_wall_s", "link", "log_path"}


def _leaves(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            if not prefix and k in NOT_THE_FLIGHT:
                continue
            yield from _leaves(v, f"{prefix}.{k}")
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _leaves(v, f"{prefix}[{i}]")
    else:
        yield prefix, d


def assert_same_flight(a: dict, b: dict, tol: float = 1e-9) -> None:
    la, lb = dict(_leaves(a)), dict(_leaves(b))
    assert la.keys() == lb.keys()
    for k, va in la.items():
        vb = lb[k]
        if isinstance(va, float) and isinstance(vb, float):
            assert math.isclose(va, vb, rel_tol=tol, abs_tol=tol), f"{k}: {va} != {vb}"
        else:
            assert va == vb, f"{k}: {va!r} != {vb!r}"


@pytest.fixture(scope="module")
def paper_sim():
    # the approach and the start of the 10 N regulation (contact, tracking, tank)
    return load_config(), load_scenario("paper-sim", ["scenario.duration_s=7.5"])


@pytest.fixture(scope="module")
def inproc(paper_sim):
    return run_inproc(*paper_sim)


@pytest.mark.parametrize("transport", ["udp", "serial"])
def test_lockstep_flight_over_the_link_equals_the_in_process_flight(paper_sim, inproc, transport):
    linked = run_sim(*paper_sim, transport=transport)
    s = linked.summary
    assert s["transport"] == transport and s["lockstep"] is True
    assert s["link"]["app_status"] == "completed"
    assert_same_flight(inproc.summary, s)
    n = inproc.record.n
    # the controller read bit-identical states at bit-identical times
    assert (linked.record.view("t")[:n] == inproc.record.view("t")).all()
    assert (linked.record.view("meas")[:n] == inproc.record.view("meas")).all()
    assert (linked.record.view("out")[:n] == inproc.record.view("out")).all()
    regulate = s["phases"][1]
    assert regulate["name"] == "regulate" and regulate["force_rms_error_N"] is not None
    # no bad input on a clean link
    for side in [s["link"]["app"]] + s["link"]["plant"]:
        assert side["rx_bad_crc"] == side["rx_garbage_bytes"] == side["rx_invalid"] == 0


def test_inproc_transport_is_run_inproc(paper_sim, inproc):
    s = run_sim(*paper_sim, transport="inproc").summary
    assert s["transport"] == "inproc"
    assert_same_flight(inproc.summary, s)


def test_a_flight_that_starts_on_the_ground_at_100_hz_with_noise_matches_too():
    cfg = load_config()
    sc = load_scenario("paper-experiment", ["scenario.duration_s=3.0"])
    a = run_inproc(cfg, sc)
    b = run_sim(cfg, sc, transport="udp")
    assert b.summary["control_rate_hz"] == 100.0
    assert_same_flight(a.summary, b.summary)
