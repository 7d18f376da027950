"""`hexa fly --connect URL --scenario FILE`: the offboard app on real
hardware, for the operator (asks before arming; Ctrl-C aborts safely)."""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

import numpy as np

from offboard.config import ConfigError
from offboard.mavlink.links import open_endpoint
from offboard.mavlink.signing import load_signing_key
from offboard.mavlink.transports import LinkError
from offboard.mission import load_flight

from . import eventloop
from .mavlink_link import APP_COMPID, APP_SYSID, MavlinkAutopilotLink
from .session import EXIT_CODES, AppResult, OffboardApp

def add_fly_arguments(p: argparse.ArgumentParser, config_args: bool = True) -> argparse.ArgumentParser:
    """``hexa fly``'s flags; ``config_args=False`` leaves out --scenario,
    --config and --set (for a CLI that declares them itself)."""
    p.add_argument("--connect", required=True, metavar="URL",
                   help="serial:/dev/ttyACM0:921600, udpin://127.0.0.1:14540, udpout://HOST:PORT, zenoh/tcp/HOST:7447")
    if config_args:
        p.add_argument("--scenario", required=True, help="built-in scenario name or TOML file")
        p.add_argument("--config", default=None, help="config TOML on top of the embedded defaults")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config key (section.key=value) or a scenario key (scenario.key=value)")
    p.add_argument("--signing-key", default=None, metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--yes", action="store_true", help="arm without asking (no confirmation prompt)")
    return p


add_arguments = add_fly_arguments


def _ask_on_terminal(question: str):
    async def confirm() -> bool:
        loop = asyncio.get_running_loop()
        try:
            ans = await loop.run_in_executor(None, lambda: input(question))
        except EOFError:
            return False
        return ans.strip().lower() in ("y", "yes")
    return confirm


def fly_main(args: argparse.Namespace) -> int:
    """``hexa fly --connect URL --scenario FILE``: returns the exit code."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not getattr(args, "scenario", None):
        print("hexa fly: --scenario is required (a built-in name or a TOML file)", file=sys.stderr)
        return 2
    try:
        cfg, sc = load_flight(getattr(args, "config", None), getattr(args, "set", []) or [], args.scenario)
        if getattr(args, "signing_key", None):
            key = load_signing_key(args.signing_key)
        else:
            key = load_signing_key(cfg.link.signing_key) if cfg.link.signing_key else None
    except (ConfigError, LinkError) as e:
        print(f"hexa fly: {e}", file=sys.stderr)
        return 2
    confirm = None
    if not getattr(args, "yes", False):
        if not sys.stdin or not sys.stdin.isatty():
            print("hexa fly: refusing to arm: no terminal to ask for confirmation (stdin is not a TTY); "
                  "pass --yes to arm unattended", file=sys.stderr)
            return 2
        confirm = _ask_on_terminal(f"About to take over and ARM the vehicle on {args.connect} to fly "
                                   f"'{sc.name}' ({sc.duration_s:.0f} s). Area clear? [y/N] ")
    zenoh = args.connect.strip().startswith("zenoh")
    try:
        if zenoh:
            from offboard.px4_zenoh.link import open_zenoh_link
            from offboard.px4_zenoh.node import ZenohLinkError
            try:
                link = ep = open_zenoh_link(args.connect, cfg, app_ids=(APP_SYSID, APP_COMPID))
            except ZenohLinkError as e:
                raise LinkError(str(e)) from None
        else:
            ep = open_endpoint(args.connect, APP_SYSID, APP_COMPID, signing_key=key)
    except LinkError as e:
        print(f"hexa fly: {e}", file=sys.stderr)
        return 2

    # a real flight leaves a log too (and telemetry for the dashboard);
    # neither may stop it
    from offboard.sinks import close_sinks, make_sinks
    sinks, info = make_sinks(cfg, sc, "zenoh" if zenoh else "mavlink", True)
    for s in sinks:
        if getattr(s, "tlog", None) is not None:
            ep.tap = s.tlog.write
    if not zenoh:
        link = MavlinkAutopilotLink(ep)

    ran_on = []

    async def main() -> AppResult:
        app = OffboardApp(cfg, sc, link, confirm=confirm, sinks=sinks)
        loop = asyncio.get_running_loop()
        ran_on.append(eventloop.running_loop_name())
        try:
            loop.add_signal_handler(signal.SIGINT, app.request_abort)
        except (NotImplementedError, RuntimeError):
            pass
        try:
            return await app.run()
        finally:
            ep.close()

    try:
        res = eventloop.run(main())
    finally:
        close_sinks(sinks)
    if info.get("log_path"):
        print(f"hexa fly: flight log {info['log_path']}")
    c = res.counters
    bad = {k: v for k, v in c.items() if k.startswith("rx_") and k not in ("rx_bytes", "rx_packets") and v}
    print(f"hexa fly: {res.status}: {res.message}")
    print(f"link: {c.get('rx_packets', 0)} packets in, {c.get('tx_packets', 0)} out" + (f", bad input {bad}" if bad else "")
          + f" ({ran_on[0] if ran_on else '?'} event loop)")
    if res.latency_ns.size:
        print(f"state-in -> command-out: median {np.median(res.latency_ns) / 1e3:.0f} us, "
              f"p99 {np.percentile(res.latency_ns, 99) / 1e3:.0f} us over {res.latency_ns.size} periods")
    return EXIT_CODES.get(res.status, 1)
