"""Subcommands whose implementation lives in other layers (plant, app,
logs, telemetry, sweeps): each layer declares its flags (``add_arguments``)
and does the work; it is imported only when its command is used or its
flags are needed."""
from __future__ import annotations

import importlib

# name, help, module (with add_arguments), entry point
SIMPLE = [
    ("dashboard", "live telemetry in a browser (http://127.0.0.1:8765)", "offboard.dashboard.server", "main"),
    ("sweep", "fly a scenario over many passive environments and judge each run", "offboard.sweep", "sweep_main"),
    ("plant", "the simulated vehicle alone, as a PX4 SITL (MAVSDK udpin://0.0.0.0:14540, QGC on 14550)",
     "sitl.runner", "plant_main"),
    ("fly", "fly a scenario on real hardware (asks before arming)", "offboard.app", "fly_main"),
    ("status", "health, mode, armed, pose and link rates of an autopilot (mavsdk)", "offboard.status", "status_main"),
]


def _add(sub, name, help_text, module, func, delegate):
    p = sub.add_parser(name, help=help_text)
    importlib.import_module(module).add_arguments(p)
    p.set_defaults(func=delegate(module, func))
    return p


def add_subcommands(sub, delegate) -> None:
    for name, help_text, module, func in SIMPLE:
        _add(sub, name, help_text, module, func, delegate)

    p = sub.add_parser("telemetry", help="telemetry tools")
    tsub = p.add_subparsers(dest="telemetry_cmd", metavar="ACTION", required=True)
    _add(tsub, "echo", "print live samples (KEY: hexa/** by default, or a vehicle id)",
         "offboard.telemetry.echo", "echo_main", delegate)

    p = sub.add_parser("log", help="flight logs: list, report, replay, export")
    lsub = p.add_subparsers(dest="log_cmd", metavar="ACTION", required=True)
    importlib.import_module("flight_logs.cli").add_log_commands(lsub)
