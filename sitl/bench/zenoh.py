"""PX4 zenoh bridge benchmarks, side by side with MAVLink in one run (numbers,
no asserts): ``hexa bench --only px4_zenoh_link`` or ``python -m sitl.bench.zenoh``.

- ``realtime_250hz``: ``hexa plant --bridge zenoh`` as a separate process in
  real time (like a Pixhawk with PX4's zenoh module on the other end), the app
  here at 250 Hz over TCP on loopback; state-in -> command-out latency in the
  app (from the sample leaving zenoh's receive callback to the
  actuator_motors put), median and p99, every period answered or not.  The
  same with MAVLink over UDP (``sitl.bench.link.realtime``) right after.
- ``lockstep``: the full paper-sim, ``hexa sim --transport zenoh`` (lockstep,
  one polled session), and over UDP, real-time factors of the flight.
"""
from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time


from offboard.app import eventloop
from offboard.app.mavlink_link import APP_COMPID, APP_SYSID
from sitl.bench.link import realtime_figures
from offboard.app.session import OffboardApp
from offboard.config import load_config
from offboard.mission import load_scenario
from offboard.px4_zenoh.link import open_zenoh_link
from sitl.bench.link import realtime as mavlink_realtime
from sitl.linked import _free_tcp_port, run_sim


def realtime(rate_hz: float = 250.0, duration_s: float = 10.0) -> dict:
    sets = [f"controller.rate_hz={rate_hz}", f"scenario.duration_s={duration_s}", "telemetry.enabled=false"]
    port = _free_tcp_port()
    listen = f'px4_zenoh.listen=["tcp/127.0.0.1:{port}"]'
    cfg = load_config(None, [sets[0], sets[2]])
    sc = load_scenario("paper-sim", [sets[1]])
    cmd = [sys.executable, "-m", "sitl.runner", "--realtime", "--bridge", "zenoh", "--scenario", "paper-sim",
           "--gcs-port", "0", "--set", listen] + [a for s in sets for a in ("--set", s)]
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"), text=True)
    try:
        time.sleep(2.0)                   # the plant's session listening
        link = open_zenoh_link(f"zenoh/tcp/127.0.0.1:{port}", cfg, app_ids=(APP_SYSID, APP_COMPID))
        app = OffboardApp(cfg, sc, link, heartbeat_timeout_s=30.0, state_timeout_s=1.0)
        try:
            res = eventloop.run(app.run())
        finally:
            link.close()
    finally:
        plant.terminate()
        out, _ = plant.communicate(timeout=10)
    return realtime_figures(res, app, out, rate_hz, duration_s)


def lockstep(transport: str, runs: int = 3) -> dict:
    """The median of ``runs`` flights after a warm-up flight (as the link group's)."""
    cfg = load_config()
    run_sim(cfg, load_scenario("paper-sim", ["scenario.duration_s=2"]), transport)
    flights = [run_sim(cfg, load_scenario("paper-sim"), transport).summary for _ in range(max(1, runs))]
    s = sorted(flights, key=lambda f: f["real_time_factor"])[len(flights) // 2]
    return {"sim_time_s": s["sim_time_s"], "wall_time_s": s["wall_time_s"], "real_time_factor": s["real_time_factor"],
            "app_latency_median_us": s["link"]["latency_us"]["median"],
            "real_time_factor_runs": [round(f["real_time_factor"], 1) for f in flights]}


def run() -> dict:
    out = {"zenoh_realtime_250hz": realtime(), "mavlink_realtime_250hz": mavlink_realtime(250.0, 10.0),
           "zenoh_lockstep_paper_sim": lockstep("zenoh"), "udp_lockstep_paper_sim": lockstep("udp")}
    out["targets"] = {"zenoh_latency_median_us_max": 300.0, "zenoh_latency_p99_us_max": 1500.0,
                      "zenoh_lockstep_rtf_min": 30.0}
    return out


if __name__ == "__main__":
    t0 = time.perf_counter()
    print(json.dumps(run(), indent=2))
    print(f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
