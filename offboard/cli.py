"""`hexa`: the field operator's command line.

Every subcommand turns bad input into one line on stderr and a non-zero exit
(2 for usage/config errors), never a traceback; Ctrl-C exits 130 quietly.
Subcommands import their layers lazily so `hexa --help` is instant.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _add_config_args(p: argparse.ArgumentParser, scenario_default: str | None = "paper-sim") -> None:
    p.add_argument("--scenario", default=scenario_default, metavar="NAME|FILE",
                   help="built-in scenario name or a scenario TOML file (default: %(default)s)")
    p.add_argument("--config", metavar="FILE", help="config TOML on top of the embedded defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key (tank.eta1=0.7) or scenario key "
                        "(scenario.phases.regulate.force_N=12); repeatable, validated")
    p.add_argument("--seed", type=int, help="random seed (sensor noise)")


def load_inputs(args):
    """(Config, Scenario) from --config/--set/--scenario, validated."""
    from .config import load_config
    from .mission import load_scenario
    sets = list(getattr(args, "set", []) or [])
    if getattr(args, "no_tank", False):
        sets.append("tank.enabled=false")
    if getattr(args, "topology", None):
        sets.append(f'tank.topology="{args.topology}"')
    if getattr(args, "seed", None) is not None:
        sets.append(f"sim.seed={args.seed}")
    cfg_sets = [s for s in sets if not s.strip().startswith("scenario.")]
    sc_sets = [s for s in sets if s.strip().startswith("scenario.")]
    for s in sets:
        if "=" not in s:
            from .config import ConfigError
            raise ConfigError(f"--set {s!r}: expected KEY=VALUE")
    cfg = load_config(args.config, cfg_sets)
    sc = load_scenario(args.scenario, sc_sets)
    return cfg, sc


def cmd_sim(args) -> int:
    from flight_logs.summary import format_table
    from .config import ConfigError
    cfg, sc = load_inputs(args)
    if args.log_dir is not None:
        import dataclasses
        cfg = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, dir=args.log_dir))
    if args.no_log:
        import dataclasses
        cfg = dataclasses.replace(cfg, log=dataclasses.replace(cfg.log, enabled=False))
    if args.no_telemetry:
        import dataclasses
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    from .run import fly_simulation
    key = None
    if args.signing_key:
        from .mavlink.links import LinkError, load_signing_key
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
    return 0


def cmd_config(args) -> int:
    from .config import describe, load_config, to_dict
    if args.describe:
        for key, default, unit, doc in describe():
            print(f"{key:<45} {str(default):<28} {unit:<10} {doc}")
        return 0
    cfg = load_config(args.config, args.set)
    print(json.dumps(to_dict(cfg), indent=2))
    return 0


def cmd_scenarios(args) -> int:
    from .mission import builtin_scenarios, load_scenario
    for name in builtin_scenarios():
        sc = load_scenario(name)
        print(f"{name:<22} {sc.duration_s:6.1f} s  {sc.description}")
    return 0


def cmd_bench(args) -> int:
    from .bench import bench_main
    return bench_main(args)


def _delegate(module: str, func: str):
    def run(args):
        import importlib
        try:
            mod = importlib.import_module(module)
        except ImportError as e:
            print(f"hexa: this command is not available in this build ({e})", file=sys.stderr)
            return 2
        return getattr(mod, func)(args) or 0
    return run


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hexa", description="Energy-tank wrench/impedance control of a fully-actuated hexarotor: simulator, offboard app, logs, telemetry.")
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND")

    p = sub.add_parser("sim", help="fly a scenario against the built-in plant (the main job)")
    _add_config_args(p)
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
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("config", help="print the effective config, or the reference of every key")
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--describe", action="store_true", help="every key with default, unit and meaning")
    p.set_defaults(func=cmd_config)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("bench", help="measure the speed targets (medians)")
    p.add_argument("--only", action="append", default=[], help="run only these benchmark groups")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=cmd_bench)

    from . import cli_ext
    cli_ext.add_subcommands(sub, _delegate)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    from .config import ConfigError
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"hexa: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hexa: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as e:
        from .run import FlightFailed
        if isinstance(e, FlightFailed):
            print(f"hexa: flight failed: {e}", file=sys.stderr)
            return 3
        raise
    except BrokenPipeError:
        return 0
    except OSError as e:
        if os.environ.get("HEXA_DEBUG"):
            raise
        print(f"hexa: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
