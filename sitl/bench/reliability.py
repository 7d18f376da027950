"""Link reliability figures (a bench, no asserts): false watchdog trips over
clean real-time flights against a plant in its own process, paper-sim force
tracking at 5 % loss beside a clean baseline, lost states under 50 garbage
datagrams/s on the app's port.

    python -m sitl.bench.reliability [--runs 50] [--duration 4]
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from offboard.app import eventloop


def fly_against_a_plant_process(scenario: str = "paper-sim", sets=(), sinks=(), lockstep: bool = False, **app_kwargs):
    """``hexa plant`` (real time, or ``lockstep``) in its own process, the app
    here, over UDP: a stall of this process leaves the plant running and its
    states queued (in lockstep: the plant waiting for the answer).
    Returns (AppResult, OffboardApp, the plant's stdout)."""
    import subprocess
    import sys

    from offboard.app.mavlink_link import APP_COMPID, APP_SYSID, MavlinkAutopilotLink
    from offboard.app.session import OffboardApp
    from offboard.config import load_config
    from offboard.mavlink.links import MavlinkEndpoint
    from offboard.mavlink.transports import UdpTransport
    from offboard.mission import load_scenario

    cfg_sets = [s for s in sets if not s.startswith("scenario.")]
    cfg, sc = load_config(None, cfg_sets), load_scenario(scenario, [s for s in sets if s.startswith("scenario.")])
    t_app = UdpTransport(("127.0.0.1", 0))
    port = t_app.local[1]
    cmd = [sys.executable, "-m", "sitl.runner", "--lockstep" if lockstep else "--realtime", "--scenario", scenario,
           "--offboard-port", str(port), "--offboard-listen-port", "0", "--gcs-port", "0"] + \
        [a for s in sets for a in ("--set", s)]
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        ep = MavlinkEndpoint(t_app, APP_SYSID, APP_COMPID, name=f"udpin://127.0.0.1:{port}")
        app_kwargs.setdefault("heartbeat_timeout_s", 90.0)      # a cold numba cache compiles first
        app = OffboardApp(cfg, sc, MavlinkAutopilotLink(ep), sinks=list(sinks), **app_kwargs)
        res = eventloop.run(app.run())
        ep.close()
    finally:
        plant.terminate()
        try:
            out, _ = plant.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            plant.kill()
            out, _ = plant.communicate()
    return res, app, out


def clean_runs(n: int, duration_s: float) -> dict:
    """n clean real-time paper-sim flights: how many did the watchdog stop?"""
    trips, statuses, late, max_age, lost = [], [], 0, [], 0
    for i in range(n):
        res, app, _ = fly_against_a_plant_process(sets=[f"scenario.duration_s={duration_s}"])
        statuses.append(res.status)
        if res.status != "completed":
            trips.append(f"run {i}: {res.status}: {res.message[:160]}")
        late += app.stats["late"]
        lost += app.stats["lost"]
        max_age.append(app.stats["max_state_age_ms"])
    return {"runs": n, "duration_s": duration_s, "completed": statuses.count("completed"),
            "false_trips": len(trips), "trips": trips, "late_states_total": late, "lost_states_total": lost,
            "max_state_age_ms_worst": float(np.max(max_age)) if max_age else None}


def _linked(cfg, sc, **kw):
    from sitl.linked import fly_linked, summarize_linked
    res, ap, app = asyncio.run(fly_linked(cfg, sc, "udp", **kw))
    return res, app, summarize_linked(res, app, ap, app.cfg, sc, "udp", False, 1.0)


def _faulty(t, hook):
    from sitl.link_faults import FaultyTransport
    return FaultyTransport(t, rx_hook=hook)


def loss_5_percent() -> dict:
    from offboard.config import load_config
    from offboard.mission import load_scenario
    cfg, sc = load_config(), load_scenario("paper-sim")
    rng_a, rng_p = random.Random(1), random.Random(2)

    def drop(rng, mid):
        def hook(datagrams):
            return [d for d in datagrams if not (len(d) > 9 and (d[7] | d[8] << 8 | d[9] << 16) == mid
                                                 and rng.random() < 0.05)]
        return hook
    base = _linked(cfg, sc)[2]
    res, app, s = _linked(cfg, sc, plant_kwargs={"lockstep_grace_s": 0.02},
                          wrap_app_transport=lambda t: _faulty(t, drop(rng_a, mav.MAVLINK_MSG_ID_ODOMETRY)),
                          wrap_plant_transport=lambda t: _faulty(t, drop(rng_p, mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET)))

    def rms(summary):
        return {p["name"]: p["force_rms_error_N"] for p in summary["phases"]}
    return {"clean": rms(base), "loss_5pct": rms(s), "status": res.status, "lost_states": app.stats["lost"],
            "target_regulate_N": 0.1}


def garbage_50_per_s(seconds: float | None = None) -> dict:
    """50 random datagrams/s on the app's port: from a third process (another
    sender: dropped unread) and on the path from the plant (parsed, reset at
    each datagram)."""
    from offboard.config import load_config
    from offboard.mission import load_scenario
    cfg, sc = load_config(), load_scenario("paper-sim")
    rng = random.Random(4)
    every = max(1, int(round(cfg.controller.rate_hz / 50.0)))
    n = {"k": 0, "sent": 0}

    def on_path(datagrams):
        out = []
        for d in datagrams:
            out.append(d)
            n["k"] += 1
            if n["k"] % every == 0:
                g = os.urandom(rng.randrange(1, 120))
                out.append(bytes([0xFD, rng.randrange(30, 256)]) + g if n["sent"] % 2 else g)
                n["sent"] += 1
        return out
    res, app, s = _linked(cfg, sc, wrap_app_transport=lambda t: _faulty(t, on_path))
    path = {"status": res.status, "garbage_datagrams": n["sent"], "lost_states": app.stats["lost"],
            "states": app.stats["received"], "truncated": res.counters.get("rx_truncated", 0)}
    # a third process's garbage at 50/s, wall clock, during a real-time flight
    stop = threading.Event()
    port = {}

    def third():
        s_ = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        k = 0
        while not stop.is_set():
            if "p" in port:
                s_.sendto(os.urandom(rng.randrange(1, 120)), port["p"])
                k += 1
            time.sleep(0.02)
        port["sent"] = k

    def learn(app_):
        port["p"] = app_.link.ep.transport.local
    th = threading.Thread(target=third, daemon=True)
    th.start()
    try:
        res2, app2, _ = _linked(cfg, load_scenario("paper-sim", ["scenario.duration_s=8"]), realtime=True, on_app=learn)
    finally:
        stop.set()
        th.join()
    return {"on_the_path_lockstep": path,
            "third_process_realtime": {"status": res2.status, "garbage_datagrams": port.get("sent", 0),
                                       "lost_states": app2.stats["lost"], "late_states": app2.stats["late"],
                                       "foreign_dropped": res2.counters.get("rx_foreign", 0)},
            "target_lost_states": 0}


def run(runs: int = 50, duration_s: float = 4.0) -> dict:
    return {"loss_5pct": loss_5_percent(), "garbage_50_per_s": garbage_50_per_s(),
            "clean_realtime": clean_runs(runs, duration_s)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.bench.reliability")
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--only", choices=("loss", "garbage", "clean"), default=None)
    a = p.parse_args(argv)
    if a.only == "loss":
        out = loss_5_percent()
    elif a.only == "garbage":
        out = garbage_50_per_s()
    elif a.only == "clean":
        out = clean_runs(a.runs, a.duration)
    else:
        out = run(a.runs, a.duration)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
