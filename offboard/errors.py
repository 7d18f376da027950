"""The exceptions a command turns into one line and an exit code (no
imports: `hexa --help` loads this)."""
from __future__ import annotations


class ConfigError(ValueError):
    """Bad configuration or scenario: the message is one line, names the key (exit 2)."""


class CommandFailed(Exception):
    """A command that ran but did not achieve its goal: one line, this exit code."""

    exit_code = 3
    prefix = "failed"
