"""Just enough TOML writing for scenario files (tomllib only reads).

Floats are written with ``repr``, which round-trips exactly, so a scenario
written here and read back with ``load_scenario`` is the same scenario bit
for bit.
"""
from __future__ import annotations

import json
import math
import re

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def value(v) -> str:
    """A TOML literal (also the value side of a ``--set KEY=VALUE``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)   # a TOML basic string for anything printable
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {value(x)}" for k, x in v.items()) + " }"
    if hasattr(v, "item"):      # numpy scalar
        return value(v.item())
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def dumps(data: dict, header: str = "") -> str:
    """TOML text of a nested mapping: scalars first, then tables, then arrays
    of tables (``[[walls]]``)."""
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    if lines:
        lines.append("")

    def emit(d: dict, path: list[str]) -> None:
        scalars = [(k, v) for k, v in d.items() if not isinstance(v, dict) and not _is_table_array(v)]
        tables = [(k, v) for k, v in d.items() if isinstance(v, dict)]
        arrays = [(k, v) for k, v in d.items() if _is_table_array(v)]
        for k, v in scalars:
            lines.append(f"{_key(k)} = {value(v)}")
        for k, v in tables:
            if not v:
                continue
            lines.append("")
            lines.append("[" + ".".join(_key(p) for p in path + [k]) + "]")
            emit(v, path + [k])
        for k, v in arrays:
            for item in v:
                lines.append("")
                lines.append("[[" + ".".join(_key(p) for p in path + [k]) + "]]")
                emit(item, path + [k])

    emit(data, [])
    return "\n".join(lines) + "\n"
