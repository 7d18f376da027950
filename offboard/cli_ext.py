"""Subcommands whose implementation lives in other layers (plant, app,
logs, telemetry, sweeps): their flags are declared here or by the layer's
``add_arguments``; the work happens there, imported only when used."""
from __future__ import annotations

import importlib


def _args_from(module: str, fn: str = "add_arguments"):
    def add(p):
        getattr(importlib.import_module(module), fn)(p)
    return add


def add_subcommands(sub, add_config_args, delegate) -> None:
    p = sub.add_parser("dashboard", help="live telemetry in a browser (http://127.0.0.1:8765)")
    _args_from("offboard.dashboard.server")(p)
    p.set_defaults(func=delegate("offboard.dashboard.server", "main"))

    p = sub.add_parser("telemetry", help="telemetry tools")
    tsub = p.add_subparsers(dest="telemetry_cmd", metavar="ACTION", required=True)
    e = tsub.add_parser("echo", help="print live samples (KEY: hexa/** by default, or a vehicle id)")
    _args_from("offboard.telemetry.echo")(e)
    e.set_defaults(func=delegate("offboard.telemetry.echo", "echo_main"))

    p = sub.add_parser("log", help="flight logs: list, report, replay, export")
    lsub = p.add_subparsers(dest="log_cmd", metavar="ACTION", required=True)
    importlib.import_module("flight_logs.cli").add_log_commands(lsub)

    p = sub.add_parser("sweep", help="fly a scenario over many passive environments and judge each run")
    _args_from("offboard.sweep")(p)
    p.set_defaults(func=delegate("offboard.sweep", "sweep_main"))

    p = sub.add_parser("plant", help="the simulated vehicle alone, as a PX4 SITL (MAVSDK udpin://0.0.0.0:14540, QGC on 14550)")
    _args_from("sitl.runner")(p)
    p.set_defaults(func=delegate("sitl.runner", "plant_main"))

    p = sub.add_parser("fly", help="fly a scenario on real hardware (asks before arming)")
    _args_from("offboard.app")(p)
    p.set_defaults(func=delegate("offboard.app", "fly_main"))

    p = sub.add_parser("status", help="health, mode, armed, pose and link rates of an autopilot (mavsdk)")
    _args_from("offboard.status")(p)
    p.set_defaults(func=delegate("offboard.status", "status_main"))
