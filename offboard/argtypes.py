"""Argument types and output checks for the operator's commands: bad input is
refused with one line, before anything flies (light: `hexa --help` may
import it)."""
from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile

from .errors import ConfigError


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit 2)."""

    def error(self, message: str):
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        sys.exit(2)


def _number(kind, text: str, test, what: str):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {'an integer' if kind is int else 'a number'}") from None
    if kind is float and v != v:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number")
    if not test(v):
        raise argparse.ArgumentTypeError(f"{text!r}: must be {what}")
    return v


def positive_int(text: str) -> int:
    return _number(int, text, lambda v: v >= 1, ">= 1")


def non_negative_int(text: str) -> int:
    return _number(int, text, lambda v: v >= 0, ">= 0")


def positive_float(text: str) -> float:
    return _number(float, text, lambda v: 0 < v < float("inf"), "> 0 and finite")


def port(text: str) -> int:
    return _number(int, text, lambda v: 0 <= v <= 65535, "a port number in [0, 65535]")


ENDPOINT_FORM = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


def zenoh_endpoint(text: str) -> str:
    """A zenoh endpoint, ``<protocol>/<address>`` (tcp/127.0.0.1:7447)."""
    if not ENDPOINT_FORM.match(text):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a zenoh endpoint <protocol>/<address>, "
                                         "e.g. tcp/127.0.0.1:7447")
    return text


def writable_dir(path: str, what: str) -> None:
    """Check that files can be written in folder ``path`` (which may not exist
    yet: its nearest existing parent must take them); leaves nothing behind."""
    p = os.path.abspath(path)
    if os.path.exists(p) and not os.path.isdir(p):
        raise ConfigError(f"{what} {path}: is a file, expected a folder")
    base = p
    while not os.path.exists(base):
        base = os.path.dirname(base)
    if not os.path.isdir(base):
        raise ConfigError(f"{what} {path}: {base} is a file, not a folder")
    try:
        with tempfile.NamedTemporaryFile(dir=base, prefix=".hexa-write-check-"):
            pass
    except OSError as e:
        raise ConfigError(f"{what} {path}: cannot write there ({e.strerror or e})") from None


def writable_file(path: str, what: str) -> None:
    """Check that ``path`` can be written (its folder is created if needed)."""
    if os.path.isdir(path):
        raise ConfigError(f"{what} {path}: is a folder, expected a file path")
    try:
        writable_dir(os.path.dirname(os.path.abspath(path)) or ".", "folder")
    except ConfigError as e:
        raise ConfigError(f"{what} {path}: {e}") from None


def unreachable(endpoints, timeout_s: float = 2.0) -> list[str]:
    """The tcp/ endpoints nothing listens on (others are not probed)."""
    import socket
    bad = []
    for e in endpoints:
        proto, _, addr = e.partition("/")
        if proto != "tcp":
            continue
        host, _, p = addr.rpartition(":")
        try:
            with socket.create_connection((host.strip("[]"), int(p)), timeout=timeout_s):
                pass
        except (OSError, ValueError):
            bad.append(e)
    return bad
