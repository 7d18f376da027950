"""`hexa bench --only flights`: the flight figures the README quotes, each
flown under the conditions stated beside it (embedded defaults, seed 0).

- paper-sim in process: force RMS error in regulate and sinusoid, the
  passivity verdict figure (largest rise of the energy excess over any
  interval) with the tank, and the excess without it; the same at 100 Hz;
- paper-experiment in process (noisy 100 Hz state, landed start): force RMS
  error over the force steps;
- paper-sim over UDP in lockstep with the flight log and telemetry on, as
  `hexa sim` flies it: real-time factor of the flight and setup time.
"""
from __future__ import annotations

import tempfile


def _phase(summary: dict, name: str) -> dict:
    return next(p for p in summary["phases"] if p["name"] == name)


def _generation(summary: dict) -> float:
    pa = summary["passivity"]
    return float(pa.get("max_generation_J", pa["max_energy_excess_J"]))


def run() -> dict:
    from offboard.config import load_config
    from offboard.mission import load_scenario
    from sitl.inproc import run_inproc
    from sitl.run import fly_simulation
    out = {}
    quiet = ["log.enabled=false", "telemetry.enabled=false"]
    sc = load_scenario("paper-sim")
    for rate in (250, 100):
        cfg = load_config(None, quiet + [f"controller.rate_hz={rate}"])
        s = run_inproc(cfg, sc).summary
        out[f"paper_sim_{rate}hz_regulate_rms_N"] = _phase(s, "regulate")["force_rms_error_N"]
        out[f"paper_sim_{rate}hz_sinusoid_rms_N"] = _phase(s, "sinusoid")["force_rms_error_N"]
        out[f"paper_sim_{rate}hz_max_generation_J"] = _generation(s)
        out[f"paper_sim_{rate}hz_verdict"] = s.get("verdict")
    s = run_inproc(load_config(None, quiet + ["tank.enabled=false"]), sc).summary
    out["paper_sim_no_tank_max_generation_J"] = _generation(s)
    out["paper_sim_no_tank_active_generation_s"] = s["passivity"]["active_generation_s"]
    s = run_inproc(load_config(None, quiet), load_scenario("paper-experiment")).summary
    out["paper_experiment_regulate_rms_N"] = _phase(s, "regulate")["force_rms_error_N"]
    out["paper_experiment_max_generation_J"] = _generation(s)
    with tempfile.TemporaryDirectory() as d:
        cfg = load_config(None, [f'log.dir="{d}"'])
        s = fly_simulation(cfg, sc, transport="udp", quiet=True)
    out["hexa_sim_udp_lockstep_with_log_and_telemetry_real_time_factor"] = s["real_time_factor"]
    out["hexa_sim_udp_lockstep_setup_wall_s"] = s.get("setup_wall_s")
    return out
