"""Subcommands whose implementation lives in other layers (plant, app,
logs, telemetry, sweeps): their flags are declared here, the work there."""
from __future__ import annotations


def add_subcommands(sub, add_config_args, delegate) -> None:
    pass
