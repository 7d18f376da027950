"""`hexa`: the field operator's command line.

The commands are found as entry points of the ``hexa.commands`` group
(``offboard/commands.py``, ``sitl/commands.py``); only the chosen command's
module is imported, so `hexa --help` stays instant.  Every command turns bad
input into one line on stderr and a non-zero exit (2 for usage/config
errors), never a traceback; Ctrl-C exits 130 quietly.
"""
from __future__ import annotations

import argparse
import os
import sys

from .argtypes import non_negative_int

GROUP = "hexa.commands"


def add_config_args(p: argparse.ArgumentParser, scenario_default: str | None = "paper-sim") -> None:
    """--scenario, --config, --set, --seed: the inputs of every flying command."""
    p.add_argument("--scenario", default=scenario_default, required=scenario_default is None, metavar="NAME|FILE",
                   help="built-in scenario name or a scenario TOML file" +
                        (" (default: %(default)s)" if scenario_default else ""))
    p.add_argument("--config", metavar="FILE", help="config TOML on top of the embedded defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key (tank.eta1=0.7) or scenario key "
                        "(scenario.phases.regulate.force_N=12); repeatable, validated")
    p.add_argument("--seed", type=non_negative_int, help="random seed (sensor noise)")


def load_inputs(args):
    """(Config, Scenario) from --config/--set/--scenario (and --no-tank,
    --topology, --seed), validated; --set always wins."""
    from .mission import load_flight
    sets = list(getattr(args, "set", []) or [])
    if getattr(args, "no_tank", False):
        sets.append("tank.enabled=false")
    if getattr(args, "topology", None):
        sets.append(f'tank.topology="{args.topology}"')
    if getattr(args, "seed", None) is not None:
        sets.append(f"sim.seed={args.seed}")
    return load_flight(getattr(args, "config", None), sets, args.scenario)


# ---- the flight stack's own small commands ---------------------------------

def add_no_arguments(p: argparse.ArgumentParser) -> None:
    pass


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--describe", action="store_true", help="every key with default, unit and meaning")
    p.add_argument("--json", action="store_true", help="JSON instead of TOML")


def config_main(args) -> int:
    """The effective config as TOML that ``--config`` reads back unchanged
    (or as JSON); or, with --describe, the reference of every key."""
    import json
    from flight_logs.toml_text import dumps
    from .config import PlantConfig, VehicleConfig, describe, load_config, to_dict
    if args.describe:
        # the config, then a scenario's [plant] faults (its vehicle keys are vehicle.*'s)
        vehicle_keys = {f"scenario.plant.{k}" for k, *_ in describe(VehicleConfig)}
        rows = describe() + [r for r in describe(PlantConfig, "scenario.plant.") if r[0] not in vehicle_keys]
        for key, default, unit, doc in rows:
            print(f"{key:<45} {str(default):<28} {unit:<10} {doc}")
        return 0
    cfg = load_config(args.config, args.set)
    if args.json:
        print(json.dumps(to_dict(cfg), indent=2))
    else:
        sys.stdout.write(dumps(to_dict(cfg), header="hexa config: the effective config (use with --config FILE)"))
    return 0


def scenarios_main(args) -> int:
    from .mission import builtin_scenarios, load_scenario
    for name in builtin_scenarios():
        sc = load_scenario(name)
        print(f"{name:<22} {sc.duration_s:6.1f} s  {sc.description}")
    return 0


# ---- the root -----------------------------------------------------------------

def _resolve(ref: str):
    import importlib
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def discover() -> dict:
    """name -> Command, from the installed entry points (a command whose
    package is missing from this build is left out)."""
    from importlib.metadata import entry_points
    cmds = {}
    for ep in entry_points(group=GROUP):
        try:
            cmds[ep.name] = ep.load()
        except ImportError:
            continue
    return dict(sorted(cmds.items(), key=lambda kv: (kv[1].order, kv[0])))


def _runner(ref: str):
    def run(args):
        try:
            fn = _resolve(ref)
        except ImportError as e:
            print(f"hexa: this command is not available in this build ({e})", file=sys.stderr)
            return 2
        return fn(args) or 0
    return run


def build_parser(argv=(), commands: dict | None = None) -> argparse.ArgumentParser:
    """The parser; only the command named in ``argv`` gets its flags (the
    others are listed by name and help)."""
    commands = discover() if commands is None else commands
    from .argtypes import OneLineParser
    ap = OneLineParser(prog="hexa", description="Energy-tank wrench/impedance control of a "
                                 "fully-actuated hexarotor: simulator, offboard app, logs, telemetry.")
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, c in commands.items():
        p = sub.add_parser(name, help=c.help)
        if name == chosen:
            _resolve(c.arguments)(p)
            if c.run:
                p.set_defaults(func=_runner(c.run))
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from .errors import CommandFailed, ConfigError
    try:
        ap = build_parser(argv)
        args = ap.parse_args(argv)
        if not getattr(args, "func", None):
            ap.print_help()
            return 2
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"hexa: error: {e}", file=sys.stderr)
        return 2
    except CommandFailed as e:
        print(f"hexa: {e.prefix}: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("hexa: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as e:
        if os.environ.get("HEXA_DEBUG"):
            raise
        print(f"hexa: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
