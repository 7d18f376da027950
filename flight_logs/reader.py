"""Read a ULog back as named arrays: ``topic -> field -> array`` (an array
field ``name[i]`` as one (n, count) column block), plus the topics' field
layout, so that a flight stack can put them back into its records
(:meth:`flight_logs.layout.Field.put`).  Generic: no record is known here.

Every problem a user can cause (missing file, not a ULog, cut in its
header) is a :class:`LogError` with a one-line message.
"""
from __future__ import annotations

import contextlib
import io
import os
import re

import numpy as np

__all__ = ["LogError", "open_ulog", "joined_info", "topic_fields", "topic_arrays"]


class LogError(Exception):
    """A log that cannot be used; the message is one line."""


def open_ulog(path: str | os.PathLike, topics: list[str] | None = None):
    """pyulog.ULog of ``path`` (pyulog's own prints are swallowed)."""
    import pyulog
    p = os.fspath(path)
    if not os.path.exists(p):
        raise LogError(f"{p}: no such file")
    if os.path.isdir(p):
        raise LogError(f"{p}: is a directory, not a log file")
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except OSError as e:
        raise LogError(f"{p}: cannot read ({e.strerror})") from None
    if len(head) < 7 or head[:7] != b"ULog\x01\x12\x35":
        raise LogError(f"{p}: not a ULog file")
    if len(head) < 16:
        raise LogError(f"{p}: ULog file cut inside its header (empty log)")
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            return pyulog.ULog(p, topics)
    except Exception as e:
        raise LogError(f"{p}: cannot parse the ULog file ({e})") from None


def joined_info(ulog, key: str) -> str | None:
    """The text of an info-multiple key (the last one), chunks joined."""
    chunks = ulog.msg_info_multiple_dict.get(key)
    return "".join(chunks[-1]) if chunks else None


_ARRAY = re.compile(r"^(.*)\[(\d+)\]$")


def topic_fields(ulog) -> dict[str, list[tuple[str, int, str]]]:
    """``topic -> [(field, count, ULog type), ...]`` in the file's order
    (instance 0; padding and the timestamp left out)."""
    out: dict[str, list[tuple[str, int, str]]] = {}
    for d in ulog.data_list:
        if d.multi_id != 0 or d.name in out:
            continue
        fields: list[list] = []
        for f in d.field_data:
            name = f.field_name
            if name.startswith("_padding") or name == "timestamp":
                continue
            m = _ARRAY.match(name)
            base = m.group(1) if m else name
            if m and fields and fields[-1][0] == base:
                fields[-1][1] += 1
            else:
                fields.append([base, 1, f.type_str])
        out[d.name] = [tuple(x) for x in fields]
    return out


def topic_arrays(ulog) -> dict[str, dict[str, np.ndarray]]:
    """``topic -> field -> values`` (instance 0): ``timestamp`` and scalar
    fields as (n,), array fields ``name[i]`` as one (n, count) array."""
    layout = topic_fields(ulog)
    out: dict[str, dict[str, np.ndarray]] = {}
    for d in ulog.data_list:
        if d.multi_id != 0 or d.name in out:
            continue
        cols = {"timestamp": d.data["timestamp"]}
        for name, count, _ in layout.get(d.name, []):
            if count == 1:
                cols[name] = d.data[name]
            else:
                cols[name] = np.stack([d.data[f"{name}[{j}]"] for j in range(count)], axis=1)
        out[d.name] = cols
    return out
