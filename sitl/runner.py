"""``hexa plant``: the simulated vehicle alone, on PX4 SITL's ports, so any
MAVLink client (MAVSDK, MAVProxy, QGroundControl, ``hexa fly``) connects to
it as to a Pixhawk.

Like PX4 SITL, the offboard API link listens on 127.0.0.1:14580 and sends to
127.0.0.1:14540 (MAVSDK's ``udpin://0.0.0.0:14540`` connects unchanged), the
GCS link listens on 127.0.0.1:18570 and sends to 127.0.0.1:14550
(QGroundControl, MAVProxy).  Both learn the address of whoever talks to them.
Everything binds 127.0.0.1: the plant is never reachable from the network.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

from offboard.app import eventloop
from offboard.config import ConfigError
from offboard.mavlink.signing import load_signing_key
from offboard.mavlink.transports import LinkError, UdpTransport, open_serial, parse_url
from offboard.mission import load_flight

from .autopilot import Autopilot

HOST = "127.0.0.1"


def add_plant_arguments(p: argparse.ArgumentParser, config_args: bool = True) -> argparse.ArgumentParser:
    """``hexa plant``'s flags; ``config_args=False`` leaves out --scenario,
    --config, --set and --seed (for a CLI that declares them itself)."""
    if config_args:
        p.add_argument("--scenario", default="paper-sim", help="built-in scenario name or TOML file")
        p.add_argument("--config", default=None, help="config TOML on top of the embedded defaults")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config key (section.key=value) or a scenario key (scenario.key=value)")
        p.add_argument("--seed", type=int, default=None, help="sensor noise seed (default: sim.seed)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--realtime", dest="lockstep", action="store_false", help="wall-clock physics (default)")
    clock.add_argument("--lockstep", dest="lockstep", action="store_true",
                       help="one control period per actuator command, as fast as the client answers")
    p.set_defaults(lockstep=False)
    p.add_argument("--signing-key", default=None, metavar="FILE", help="MAVLink 2 signing key (32 bytes or 64 hex)")
    p.add_argument("--offboard-port", type=int, default=14540, help="UDP port the offboard API client listens on")
    p.add_argument("--offboard-listen-port", type=int, default=14580, help="UDP port the plant listens on for it")
    p.add_argument("--gcs-port", type=int, default=14550, help="UDP port the ground station listens on (0: no GCS link)")
    p.add_argument("--gcs-listen-port", type=int, default=18570, help="UDP port the plant listens on for the GCS")
    p.add_argument("--serial", default=None, metavar="DEVICE[:BAUD]",
                   help="serve the offboard link on a serial device instead of UDP")
    p.add_argument("--bridge", choices=["mavlink", "zenoh"], default="mavlink",
                   help="offboard link: MAVLink (PX4 <= 1.13) or PX4's zenoh bridge (PX4 >= 1.17), listening on "
                        "px4_zenoh.listen (default tcp/127.0.0.1:7447); the GCS link stays MAVLink")
    return p


add_arguments = add_plant_arguments


def _udp(listen_port: int, remote_port: int) -> UdpTransport:
    # the autopilot never reads a datagram's kernel receive time
    try:
        return UdpTransport((HOST, listen_port), (HOST, remote_port), kernel_stamps=False)
    except LinkError:
        if listen_port == 0:
            raise
        return UdpTransport((HOST, 0), (HOST, remote_port), kernel_stamps=False)


async def serve(ap: Autopilot, stop: asyncio.Event | None = None) -> None:
    """Run the autopilot until ``stop`` is set (or forever)."""
    task = asyncio.ensure_future(ap.run())
    try:
        if stop is None:
            await task
        else:
            await stop.wait()
    finally:
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass


def plant_main(args: argparse.Namespace) -> int:
    """``hexa plant``: returns the exit code."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        cfg, sc = load_flight(getattr(args, "config", None), getattr(args, "set", []) or [],
                              getattr(args, "scenario", None) or "paper-sim")
        key = load_signing_key(args.signing_key) if getattr(args, "signing_key", None) else None
        ap = Autopilot(cfg, sc, lockstep=bool(getattr(args, "lockstep", False)), seed=getattr(args, "seed", None),
                       signing_key=key)
        if getattr(args, "bridge", "mavlink") == "zenoh":
            from offboard.px4_zenoh.node import ZenohLinkError
            from .zenoh_bridge import add_zenoh_bridge
            try:
                zb = add_zenoh_bridge(ap, listen=cfg.px4_zenoh.listen, domain=cfg.px4_zenoh.domain_id,
                                      release=cfg.px4_zenoh.px4_release)
            except ZenohLinkError as e:
                raise LinkError(str(e)) from None
            where = f"PX4 zenoh bridge, domain {cfg.px4_zenoh.domain_id}, listening on {', '.join(cfg.px4_zenoh.listen)}"
            del zb
        elif getattr(args, "serial", None):
            spec = parse_url("serial:" + args.serial)
            ap.add_link(open_serial(spec.device, spec.baud), "onboard", name=str(spec))
            where = str(spec)
        else:
            t = _udp(args.offboard_listen_port, args.offboard_port)
            ap.add_link(t, "onboard", name="offboard")
            where = f"udp {t.local[0]}:{t.local[1]} -> {HOST}:{args.offboard_port}"
        if args.gcs_port:
            g = _udp(args.gcs_listen_port, args.gcs_port)
            ap.add_link(g, "gcs", name="gcs")
            where += f", GCS udp {g.local[0]}:{g.local[1]} -> {HOST}:{args.gcs_port}"
    except (ConfigError, LinkError) as e:
        print(f"hexa plant: {e}", file=sys.stderr)
        return 2
    print(f"hexa plant: {sc.name}, {'lockstep' if ap.lockstep else 'real time'}, "
          f"{ap.rate_hz:.0f} Hz control period, signing {'on' if key else 'off'}; {where}. Ctrl-C stops.")

    async def main():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        await serve(ap, stop)

    try:
        eventloop.run(main())
    except KeyboardInterrupt:
        pass
    finally:
        for ep in ap.endpoints:     # a Ctrl-C before the loop ran: a zenoh session left open hangs the exit
            ep.close()
    n = ap.answered_in_time + ap.answered_late
    print(f"hexa plant: stopped after {ap.steps_total} physics steps; {ap.answered_in_time} of {n} offboard "
          f"periods answered in time, {ap.overruns} real-time overruns")
    return 0


def main(argv=None) -> int:
    return plant_main(add_plant_arguments(argparse.ArgumentParser(prog="hexa plant")).parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
