"""Link benchmarks (numbers, no asserts): ``python -m sitl.bench.link``.

- ``lockstep_rtf``: the full paper-sim flown in lockstep over UDP on
  loopback (``hexa sim --transport udp``), real-time factor of the flight
  (t = 0 to the end: setup apart), wall time per period (both stacks, both
  sockets, the event loop), and which event loop ran it: the median of 3
  flights after a warm-up flight.
- ``realtime_250hz``: the plant as a separate process in real time (like a
  Pixhawk on the other end of the link), the app at 250 Hz; state-in ->
  command-out latency in the app (from the ODOMETRY leaving the socket to
  the SET_ACTUATOR_CONTROL_TARGET handed to it), median and p99.
- ``whole_process``: ``hexa sim`` (paper-sim, UDP lockstep, log and
  telemetry on: its defaults) and ``hexa --help`` timed as whole processes
  from the outside (interpreter start, imports, compiled-kernel load,
  plant, handshake, flight, landing, summary), median of 5 after one
  warm-up; and the setup the flight's summary reports (``setup_wall_s``).
- ``realtime_1khz``: the same at 1 kHz control: achieved command rate,
  missed periods, and whether 1 kHz is sustained (>= 99 % of the periods
  answered: the command for each state back before the plant's next
  physics step, counted by the plant).
"""
from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time

import numpy as np

from offboard.app import eventloop
from offboard.app.mavlink_link import APP_COMPID, APP_SYSID, MavlinkAutopilotLink
from offboard.app.session import OffboardApp
from offboard.config import load_config
from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.transports import UdpTransport
from offboard.mission import load_scenario
from sitl.linked import run_sim


def lockstep_rtf(duration_s: float | None = None, runs: int = 3) -> dict:
    """The median of ``runs`` flights after one warm-up flight (the first
    flight of a process also pays first-call costs outside the compiled
    kernels; the cold start is ``whole_process``'s): each flight's figures
    in ``*_runs``, the median flight's as the figure."""
    cfg = load_config()
    sc = load_scenario("paper-sim", [f"scenario.duration_s={duration_s}"] if duration_s else [])
    run_sim(cfg, load_scenario("paper-sim", ["scenario.duration_s=2"]), "udp")
    flights = [run_sim(cfg, sc, "udp").summary for _ in range(max(1, runs))]
    s = sorted(flights, key=lambda f: f["real_time_factor"])[len(flights) // 2]
    n = int(round(s["sim_time_s"] * s["control_rate_hz"]))
    return {"sim_time_s": s["sim_time_s"], "wall_time_s": s["wall_time_s"], "real_time_factor": s["real_time_factor"],
            "wall_us_per_period": s["wall_time_s"] / n * 1e6 if n else None, "setup_wall_s": s["setup_wall_s"],
            "event_loop": eventloop.loop_name(), "app_latency_median_us": s["link"]["latency_us"]["median"],
            "real_time_factor_runs": [round(f["real_time_factor"], 1) for f in flights],
            "setup_wall_s_runs": [round(f["setup_wall_s"], 3) for f in flights]}


def whole_process(runs: int = 5) -> dict:
    """Wall seconds of ``hexa sim`` and ``hexa --help`` as processes (median of
    ``runs`` after one warm-up), with the last flight's real-time factor and setup."""
    import tempfile
    hexa = [sys.executable, "-m", "offboard.cli"]

    def timed(args, cwd):
        t0 = time.perf_counter()
        p = subprocess.run(hexa + args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t0, p.returncode

    with tempfile.TemporaryDirectory() as d:
        sim = ["sim", "--quiet", "--log-dir", d, "--json", os.path.join(d, "s.json")]
        out = {}
        for name, args in (("hexa_sim", sim), ("hexa_help", ["--help"])):
            timed(args, d)
            walls, codes = zip(*(timed(args, d) for _ in range(runs)))
            out[f"{name}_wall_s_median"] = float(np.median(walls))
            out[f"{name}_wall_s_min"] = float(np.min(walls))
            out[f"{name}_exit_codes"] = sorted(set(codes))
        s = json.loads(open(os.path.join(d, "s.json")).read())
    out["hexa_sim_real_time_factor"] = s["real_time_factor"]
    out["hexa_sim_setup_wall_s"] = s["setup_wall_s"]
    return out


def realtime(rate_hz: float, duration_s: float) -> dict:
    """Plant in a subprocess (real time), app here; latency in the app."""
    sets = [f"controller.rate_hz={rate_hz}", f"scenario.duration_s={duration_s}"]
    cfg = load_config(None, [sets[0]])
    sc = load_scenario("paper-sim", [sets[1]])
    t_app = UdpTransport(("127.0.0.1", 0))
    port = t_app.local[1]
    cmd = [sys.executable, "-m", "sitl.runner", "--realtime", "--scenario", "paper-sim", "--offboard-port", str(port),
           "--offboard-listen-port", "0", "--gcs-port", "0"] + [a for s in sets for a in ("--set", s)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
    try:
        ep = MavlinkEndpoint(t_app, APP_SYSID, APP_COMPID, name=f"udpin://127.0.0.1:{port}")
        # a shared machine stalls processes for tens of ms: measure through it
        app = OffboardApp(cfg, sc, MavlinkAutopilotLink(ep), heartbeat_timeout_s=30.0, state_timeout_s=1.0)
        res = eventloop.run(app.run())
        ep.close()
    finally:
        plant.terminate()
        out, _ = plant.communicate(timeout=10)
    return realtime_figures(res, app, out, rate_hz, duration_s)


def realtime_figures(res, app, plant_out: str, rate_hz: float, duration_s: float) -> dict:
    """What a real-time flight against a plant process says about the link:
    periods answered and missed (from the record), the plant's own count of
    periods answered in time (from its closing line), and the app's
    state-in -> command-out latency."""
    m = re.search(r"(\d+) of (\d+) offboard periods answered in time, (\d+) real-time overruns", plant_out or "")
    in_time, n_per, overruns = (int(m.group(1)), int(m.group(2)), int(m.group(3))) if m else (0, 0, -1)
    lat = res.latency_ns[:res.n_flight] / 1e3
    t = res.record.view("t")[:res.n_flight]
    steps = np.round(np.diff(t) / app.Ts).astype(int) if t.size > 1 else np.zeros(0, int)
    missed = int(np.sum(np.maximum(steps - 1, 0)))
    return {"rate_hz": rate_hz, "status": res.status, "periods": int(round(duration_s * rate_hz)),
            "answered": int(res.n_flight),
            "plant_periods_answered_in_time": in_time, "plant_offboard_periods": n_per,
            "in_time_fraction": in_time / n_per if n_per else 0.0, "plant_overruns": overruns,
            "missed_periods": missed,
            "achieved_rate_hz": res.n_flight / (float(t[-1] - t[0]) + app.Ts) if t.size else 0.0,
            "answered_fraction": res.n_flight / max(1, res.n_flight + missed),
            "latency_median_us": float(np.median(lat)) if lat.size else None,
            "latency_p99_us": float(np.percentile(lat, 99)) if lat.size else None,
            "latency_max_us": float(np.max(lat)) if lat.size else None}


def run() -> dict:
    out = {"lockstep_udp_paper_sim": lockstep_rtf(), "whole_process": whole_process()}
    out["realtime_250hz"] = realtime(250.0, 10.0)
    r = realtime(1000.0, 5.0)
    r["sustained"] = bool(r["status"] == "completed" and r["in_time_fraction"] >= 0.99 and r["missed_periods"] == 0)
    out["realtime_1khz"] = r
    out["targets"] = {"lockstep_rtf_min": 50.0, "latency_median_us_max": 200.0, "latency_p99_us_max": 1000.0,
                      "hexa_sim_wall_s_max": 2.0, "hexa_help_wall_s_max": 0.3}
    return out


if __name__ == "__main__":
    t0 = time.perf_counter()
    print(json.dumps(run(), indent=2))
    print(f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
