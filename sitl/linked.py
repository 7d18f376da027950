"""``hexa sim --transport udp|serial|zenoh|inproc``: the plant and the offboard
app connected over real MAVLink (or PX4's zenoh bridge), in one process.

Both run in the *same asyncio loop* on purpose: in lockstep they take turns
(state out, command back), so one loop has no thread hand-offs, no GIL
ping-pong and a deterministic order, while every byte still crosses a real
UDP socket pair on 127.0.0.1 or a pseudo-terminal pair -- the code paths
are exactly those of ``hexa plant`` + ``hexa fly``.

Lockstep: the plant is frozen until the app's ARM (in OFFBOARD) is ACKed;
the first state after it is the flight's t = 0, and each answered state
advances the physics by exactly one control period, so the state sequence,
timestamps (t = k Ts) and float32 quantisation are those of ``run_inproc``
and the summary agrees with it to rounding.  The plant's truth rows (keyed
by ODOMETRY ``time_usec``) are completed with the app's accepted command
frame in the same process (``sitl.world.AppTruth``).
``wall_time_s`` and the real-time factor cover the flight (t = 0 to the end
of the scenario), not the connect/preflight/arming preamble, which
``setup_wall_s`` reports.
"""
from __future__ import annotations

import asyncio
import os
import socket
import time
import tty

import numpy as np


from offboard.app import eventloop
from offboard.app.mavlink_link import APP_COMPID, APP_SYSID, MavlinkAutopilotLink
from offboard.app.session import AppResult, OffboardApp
from offboard.config import Config
from offboard.mavlink.links import MavlinkEndpoint
from offboard.mavlink.signing import load_signing_key
from offboard.mavlink.transports import FdTransport, UdpTransport, open_serial
from offboard.mission import Scenario
from offboard.mission import effective_config
from sitl.inproc import SimResult, run_inproc
from sitl.verdict import flight_verdict
from sitl.world import AppTruth, summary_of

TRANSPORTS = ("udp", "serial", "zenoh", "inproc")


class SimLinkError(RuntimeError):
    """The linked simulation did not fly to the end: the message says why."""


class SimLinkRefused(SimLinkError):
    """The app refused to fly (preflight: latency, rate, autopilot...): the message says why."""


async def fly_linked(cfg: Config, sc: Scenario, transport: str = "udp", realtime: bool = False, *,
                     sinks=(), seed: int | None = None, signing_key: bytes | None = None,
                     app_signing_key: bytes | None = ..., true_vehicle=None, app_kwargs=None,
                     plant_kwargs=None, wrap_app_transport=None, wrap_plant_transport=None,
                     plant_settle_s: float = 0.0, on_app=None):
    """Start the plant and the app in this loop; return (AppResult, Autopilot).

    ``wrap_*_transport(t)`` may wrap a transport (tests inject faults);
    ``plant_settle_s``: after the app returns, let the plant run until it is
    disarmed and frozen, at most that long; ``on_app(app)`` sees the app
    before it runs."""
    from sitl.autopilot import Autopilot
    ap = Autopilot(cfg, sc, lockstep=not realtime, seed=seed, true_vehicle=true_vehicle,
                   signing_key=signing_key, record_truth=True, **(plant_kwargs or {}))
    closers = []
    if transport == "udp":
        t_app = UdpTransport(("127.0.0.1", 0), None, learn_remote=True)            # udpin://127.0.0.1:PORT
        # PX4-like: sends to the client; the autopilot never reads a datagram's kernel receive time
        t_plant = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", t_app.local[1]), kernel_stamps=False)
        name = f"udpin://127.0.0.1:{t_app.local[1]}"
    elif transport == "serial":
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        path = os.ttyname(slave)
        t_plant = FdTransport(master, "pty master")
        t_app = open_serial(path, 921600)
        closers.append(lambda: os.close(slave))
        name = f"serial:{path}:921600"
    elif transport != "zenoh":
        raise ValueError(f"transport {transport!r}: expected udp, serial or zenoh")
    if transport == "zenoh":
        # PX4's zenoh bridge and the app.  Real time: two sessions over TCP on
        # loopback.  Lockstep: one session routed in memory, polled on this
        # loop -- the same keys, CDR payloads, attachments and tokens, without
        # the GIL hand-offs of zenoh's socket threads (5-9x real time over TCP
        # in one process, where the same flight over UDP makes 14x)
        from offboard.px4_zenoh.link import open_zenoh_link
        from sitl.zenoh_bridge import add_zenoh_bridge
        port = _free_tcp_port()
        eff = effective_config(cfg, sc)
        ap_ep = add_zenoh_bridge(ap, listen=[f"tcp/127.0.0.1:{port}"], domain=eff.px4_zenoh.domain_id,
                                 poll=not realtime, release=eff.px4_zenoh.px4_release)
        closers.append(ap_ep.close)
        link = ep = open_zenoh_link(f"zenoh/tcp/127.0.0.1:{port}", eff, app_ids=(APP_SYSID, APP_COMPID),
                                    share=None if realtime else ap_ep.node)
    else:
        if wrap_plant_transport is not None:
            t_plant = wrap_plant_transport(t_plant)
        if wrap_app_transport is not None:
            t_app = wrap_app_transport(t_app)
        ap.add_link(t_plant, "onboard", name="plant")
        key = signing_key if app_signing_key is ... else app_signing_key
        ep = MavlinkEndpoint(t_app, APP_SYSID, APP_COMPID, signing_key=key, name=name)
        link = MavlinkAutopilotLink(ep)
    for s in sinks:     # the flight log's raw-link recording (log.tlog), if on
        if getattr(s, "tlog", None) is not None:
            ep.tap = s.tlog.write
    # Plant and app share one process: a scheduler stall (this kind of VM
    # shows 100-180 ms even idle) freezes both, it is not a stale link; the
    # simulated watchdog allows for it (on hardware link.state_timeout_periods).
    kw = {"state_timeout_s": 0.3 if realtime else 2.0,
          # a lockstep plant waits for every answer: a state cannot go stale there
          "max_state_age_s": ... if realtime else None}
    kw.update(app_kwargs or {})
    app = OffboardApp(cfg, sc, link, sinks=sinks, truth_source=AppTruth(ap.truth_for), **kw)
    if on_app is not None:
        on_app(app)
    plant_task = asyncio.get_running_loop().create_task(ap.run())
    try:
        res = await app.run()
        # the app may give up on a dead link before the vehicle is down
        t_end = time.monotonic() + plant_settle_s
        while (ap.armed or ap.running) and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
    finally:
        plant_task.cancel()
        try:
            await plant_task
        except asyncio.CancelledError:
            pass
        ep.close()
        for c in closers:
            c()
    return res, ap, app


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_sim(cfg: Config, scenario: Scenario, transport: str = "udp", realtime: bool = False, *,
            sinks=(), seed: int | None = None, signing_key: bytes | None = None, true_vehicle=None,
            **kw) -> SimResult:
    """Fly ``scenario`` over ``transport`` and summarise it like ``run_inproc``.

    The summary's ``verdict`` says whether it completed; :class:`SimLinkError`
    only when not a single period was flown."""
    if transport == "inproc":
        return run_inproc(cfg, scenario, true_vehicle=true_vehicle, sinks=sinks, seed=seed,
                          **({"realtime": True} if realtime else {}))
    if transport not in TRANSPORTS:
        raise ValueError(f"transport {transport!r}: expected one of {', '.join(TRANSPORTS)}")
    eff = effective_config(cfg, scenario)
    if signing_key is None and eff.link.signing_key:
        signing_key = load_signing_key(eff.link.signing_key)
    wall0 = time.perf_counter()
    res, ap, app = eventloop.run(fly_linked(cfg, scenario, transport, realtime, sinks=sinks, seed=seed,
                                          signing_key=signing_key, true_vehicle=true_vehicle, **kw))
    total = time.perf_counter() - wall0
    if res.n_flight == 0 and res.status == "refused":
        raise SimLinkRefused(f"hexa sim over {transport}: the app refused to fly: {res.message}")
    if res.n_flight == 0:
        raise SimLinkError(f"hexa sim over {transport}: no period flown: {res.status}: {res.message}")
    return SimResult(summarize_linked(res, app, ap, eff, scenario, transport, realtime, total), res.record, eff, scenario)


def summarize_linked(res: AppResult, app: OffboardApp, ap, cfg: Config, sc: Scenario, transport: str,
                     realtime: bool, total_wall: float) -> dict:
    n, Ts = res.n_flight, app.Ts
    wall = res.flight_wall_s
    meta = {"scenario": sc.name, "transport": transport, "lockstep": not realtime,
            "sim_time_s": n * Ts, "wall_time_s": wall, "real_time_factor": n * Ts / wall if wall > 0 else None,
            "control_rate_hz": app.fc.controller.rate_hz, "tank_topology": cfg.tank.topology,
            "setup_wall_s": max(0.0, total_wall - wall)}
    s = summary_of(res.record, cfg, sc, meta, n=n)
    lat = res.latency_ns[:n] / 1e3
    s.update(flight_verdict(cfg, sc, res.record, n, res.status, res.reason))
    if n < app.n_flight and s["verdict"] == "completed":     # cannot happen: the app says why it stopped
        s.update(verdict="aborted", verdict_reason=f"the flight stopped at {n} of {app.n_flight} periods")
    s["link"] = {"app_status": res.status, "app_message": res.message,
                 "app": res.counters, "plant": [e.counters.as_dict() for e in ap.endpoints],
                 "latency_us": {"median": float(np.median(lat)) if lat.size else None,
                                "p99": float(np.percentile(lat, 99)) if lat.size else None}}
    return s
