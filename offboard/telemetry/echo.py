"""``hexa telemetry echo [KEY]``: print telemetry samples, one line each."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from typing import Optional, Sequence

from ..argtypes import non_negative_int, unreachable, zenoh_endpoint
from .messages import to_dict
from .zenoh_link import (DEFAULT_ENDPOINT, Received, TelemetryError, TelemetrySubscriber, close_ignoring_sigint,
                         valid_key)


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("key", nargs="?", default="hexa/**",
                   help="key expression (default hexa/**); a bare vehicle id means hexa/<id>/**")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", type=zenoh_endpoint,
                   help=f"zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--mode", choices=("peer", "client"), default="peer")
    p.add_argument("--count", type=non_negative_int, default=0, metavar="N",
                   help="exit after N samples (default: run until Ctrl-C)")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    return p


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, (tuple, list)):
        return "[" + ",".join(_fmt(x) for x in v) + "]"
    return str(v)


def format_line(r: Received, as_json: bool) -> str:
    d = to_dict(r.msg)
    if as_json:
        return json.dumps({"key": r.key, "vehicle": r.vehicle_id, "topic": r.topic, **d},
                          separators=(",", ":"))
    body = " ".join(f"{k}={_fmt(getattr(r.msg, k))}" for k in d)
    return f"{r.key} {body}"


def add_telemetry_commands(p: argparse.ArgumentParser) -> None:
    """`hexa telemetry ACTION ...` on parser ``p``."""
    sub = p.add_subparsers(dest="telemetry_cmd", metavar="ACTION", required=True)
    e = sub.add_parser("echo", help="print live samples (KEY: hexa/** by default, or a vehicle id)")
    add_arguments(e)
    e.set_defaults(func=echo_main)


def echo_main(args: Optional[argparse.Namespace | Sequence[str]] = None) -> int:
    """Run the echo; returns the process exit code (0 on Ctrl-C)."""
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_arguments(argparse.ArgumentParser(
            prog="hexa telemetry echo", description="Print telemetry samples."))
        args = parser.parse_args(None if args is None else list(args))
    key = args.key
    if "/" not in key and "*" not in key:
        key = f"hexa/{key}/**"
    connect = args.connect or [DEFAULT_ENDPOINT]
    try:
        valid_key(key)
    except ValueError as e:
        print(f"hexa telemetry echo: {e}", file=sys.stderr)
        return 2
    if args.connect:
        dead = unreachable(args.connect)
        if len(dead) == len(args.connect):
            print(f"hexa telemetry echo: nothing listens at {', '.join(dead)} (is the flight or a zenoh "
                  "router running there?)", file=sys.stderr)
            return 2
    count = int(args.count or 0)
    # SIGTERM behaves like Ctrl-C so the session is always closed.
    old_term = None
    try:
        old_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    except (ValueError, OSError):       # not the main thread
        pass
    sub = None
    n = 0
    try:
        sub = TelemetrySubscriber(key=key, connect=connect, mode=args.mode)
        for r in sub:
            sys.stdout.write(format_line(r, args.json) + "\n")
            sys.stdout.flush()
            n += 1
            if count and n >= count:
                break
    except (TelemetryError, ValueError) as e:
        print(f"hexa telemetry echo: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:           # e.g. piped into `head`
        try:
            sys.stdout = open("/dev/null", "w")
        except OSError:
            pass
    finally:
        if sub is not None:
            close_ignoring_sigint(sub)
            if sub.bad_packets:
                print(f"hexa telemetry echo: skipped {sub.bad_packets} malformed samples", file=sys.stderr)
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    return 0


if __name__ == "__main__":      # python -m offboard.telemetry.echo
    sys.exit(echo_main())
