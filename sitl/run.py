"""Orchestration of `hexa sim`: plant + flight computer over the chosen
transport, with the flight log and telemetry attached as sinks."""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from offboard.argtypes import writable_dir, writable_file
from offboard.cli import add_config_args, load_inputs
from offboard.config import Config, ConfigError
from offboard.errors import CommandFailed
from sitl.verdict import verdict_line
from offboard.mission import Scenario
from offboard.sinks import close_sinks, make_sinks


class FlightFailed(CommandFailed):
    """The simulated flight did not complete (the message says why): exit 3."""

    prefix = "flight failed"


class FlightRefused(CommandFailed):
    """The app refused to fly before arming, as ``hexa fly`` would (exit 2)."""

    exit_code = 2
    prefix = "refused"


def fly_simulation(cfg: Config, sc: Scenario, *, transport: str = "udp", realtime: bool = False,
                   quiet: bool = False, signing_key: bytes | None = None) -> dict:
    from sitl.world import TRUTH
    sinks, info = make_sinks(cfg, sc, transport, realtime, quiet, truth=TRUTH)
    summary = None
    try:
        if transport == "inproc":
            from sitl.inproc import run_inproc
            result = run_inproc(cfg, sc, sinks=sinks, realtime=realtime)
        else:
            from sitl.linked import SimLinkError, SimLinkRefused, run_sim
            try:
                result = run_sim(cfg, sc, transport=transport, realtime=realtime, sinks=sinks,
                                 signing_key=signing_key)
            except SimLinkRefused as e:
                raise FlightRefused(str(e)) from None
            except SimLinkError as e:
                raise FlightFailed(str(e)) from None
        summary = dict(result.summary)
        summary.update(info)
    finally:
        close_sinks(sinks, summary)
    return summary


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `hexa sim`."""
    add_config_args(p)
    p.add_argument("--transport", choices=["inproc", "udp", "serial", "zenoh"], default="udp",
                   help="how the app reaches the plant (default: %(default)s, real MAVLink on loopback)")
    p.add_argument("--realtime", action="store_true", help="run on the wall clock (default: lockstep, as fast as the CPU allows)")
    p.add_argument("--no-tank", action="store_true", help="disable the energy tank (the paper's Fig. 4a)")
    p.add_argument("--topology", choices=["wrench-only", "paper"], help="tank topology")
    p.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    p.add_argument("--log-dir", metavar="DIR", help="flight log folder (default: ./logs)")
    p.add_argument("--no-log", action="store_true", help="do not write a flight log")
    p.add_argument("--no-telemetry", action="store_true", help="do not publish zenoh telemetry")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes or 64 hex) for both ends")
    p.add_argument("--quiet", action="store_true", help="no progress messages")


def sim_main(args) -> int:
    """`hexa sim`: fly, print the summary table (and --json)."""
    from flight_logs.summary import format_table
    cfg, sc = load_inputs(args)
    if args.log_dir is not None:
        cfg = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, dir=args.log_dir))
    if args.no_log:
        cfg = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, enabled=False))
    if args.no_telemetry:
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    # every output is checked before take-off, not after the flight
    if cfg.log.enabled:
        writable_dir(cfg.log.dir, "--log-dir" if args.log_dir is not None else "log.dir")
    if args.json:
        writable_file(args.json, "--json")
    key = None
    if args.signing_key:
        from offboard.mavlink.signing import load_signing_key
        from offboard.mavlink.transports import LinkError
        try:
            key = load_signing_key(args.signing_key)
        except LinkError as e:
            raise ConfigError(f"--signing-key {args.signing_key}: {e}") from None
    summary = fly_simulation(cfg, sc, transport=args.transport, realtime=args.realtime,
                             quiet=args.quiet, signing_key=key)
    print(format_table(summary))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    line = verdict_line(summary)
    print(line)
    if summary.get("verdict", "completed") != "completed":
        raise FlightFailed(line)
    return 0
