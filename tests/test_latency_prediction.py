"""The model (Smith) prediction of the fused state's age, judged from the
plant's truth (offboard/control/README.md, "Latency"): it is what extends the
envelope, and its tank books every port on the sample's own timeline, so a
predicted delay stays (nearly) passive where booking the held wrench
against the delayed displacement generated energy."""
import functools

import offboard.config as config
from offboard.config import load_config
from offboard.mission import load_scenario
from sitl.inproc import run_inproc
from sitl.sweep.verdict import judge


@functools.lru_cache(maxsize=None)
def _fly(scenario, latency, prediction="model"):
    cfg = load_config(sets=[f"controller.state_latency_s={latency}", f"link.max_state_latency_s={config.MAX_STATE_LATENCY_S}",
                            f"controller.latency_prediction={prediction}"])
    res = run_inproc(cfg, load_scenario(scenario, [f"scenario.config.sensor.latency_s={latency}"]))
    ph = [p for p in res.summary["phases"] if p.get("force_rms_error_N") is not None][-1]
    return ph["force_rms_error_N"], judge(res)


def test_at_250_hz_the_model_prediction_flies_20_ms_that_the_constant_twist_cannot():
    rms, v = _fly("paper-sim", 0.02)
    assert rms <= 0.5 and v["stable"]                     # measured 0.29 N
    rms_t, v_t = _fly("paper-sim", 0.02, "twist")
    assert rms_t > 0.5 and not v_t["stable"]              # flips


def test_the_aligned_booking_keeps_a_predicted_delay_near_passive():
    """paper-sim, 12 ms told: 2.7 mJ over the worst interval (123 mJ when the
    held wrench was booked against the delayed displacement; the 1 mJ
    noise-free tolerance is still exceeded: README, weak spot)."""
    _, v = _fly("paper-sim", 0.012)
    assert v["max_generation_J"] < 0.01, v["max_generation_J"]
    assert v["stable"] and v["tank_ok"]
