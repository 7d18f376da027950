"""What `hexa` can do: each command is a small declaration (help text, where
its flags are declared, where it runs), registered as an entry point of the
``hexa.commands`` group in ``pyproject.toml``.  The root command
(``offboard.cli``) finds them there, so the flight stack never names the
harness: with ``sitl/`` deleted, its commands simply are not listed.

This module is imported by ``hexa --help``: it imports nothing.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    help: str
    arguments: str            # "module:function(parser)" declaring the flags
    run: str | None = None    # "module:function(args) -> exit code"; None: the flags set args.func
    order: int = 50           # position in `hexa --help`


# the flight stack's commands (and the log tools, which it owns for the operator)
FLY = Command("fly a scenario on real hardware (asks before arming)",
              "offboard.app.fly:add_fly_arguments", "offboard.app.fly:fly_main", 20)
STATUS = Command("health, mode, armed, pose and link rates of an autopilot (mavsdk)",
                 "offboard.status:add_arguments", "offboard.status:status_main", 30)
DASHBOARD = Command("live telemetry in a browser (http://127.0.0.1:8765)",
                    "offboard.dashboard.server:add_arguments", "offboard.dashboard.server:main", 40)
TELEMETRY = Command("telemetry tools", "offboard.telemetry.echo:add_telemetry_commands", None, 41)
LOG = Command("flight logs: list, report, replay, export", "offboard.flightlog.cli:add_log_parser", None, 50)
CONFIG = Command("print the effective config, or the reference of every key",
                 "offboard.cli:add_config_arguments", "offboard.cli:config_main", 60)
SCENARIOS = Command("list the built-in scenarios", "offboard.cli:add_no_arguments", "offboard.cli:scenarios_main", 61)
