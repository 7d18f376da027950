"""Topics of a ULog derived from numpy structured dtypes.

Generic: a flight stack declares its records once as structured dtypes and
this module turns them into ULog topics and fields, so a field added to a
record is logged without a line here.  The rules:

* a record's fields become the topic's fields, in declaration order; a
  nested sub-record flattens into ``<field>_<subfield>`` (a wrench
  ``(torque, force)`` named ``spring`` logs as ``spring_torque[3]``,
  ``spring_force[3]``); an array field of shape ``s`` logs as
  ``type[prod(s)]``, row-major;
* a record whose fields are all sub-records gives one topic per group
  (:func:`group_topics`);
* the ULog type is the field dtype's ``metadata["log"]`` if it has one
  (``"float"``, ``"uint8_t"``...), else ``double`` for floats: what the
  flight computed is logged exactly unless its owner says otherwise.

A :class:`Field` knows where its elements are in a source row (byte offset,
element kind), which is all the packer (:mod:`flight_logs.packer`) and the
reader need; ``path`` names the field in its record for reading back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: ULog base type -> numpy dtype of one element in the file
NP_TYPES = {"double": "<f8", "float": "<f4", "uint8_t": "u1", "uint32_t": "<u4",
            "int32_t": "<i4", "uint64_t": "<u8"}


@dataclass(frozen=True)
class Field:
    type: str                 # ULog base type: "double", "float", "uint8_t", ...
    name: str                 # ULog field name (arrays are type[count])
    src: str                  # source block: the name of one of the packed arrays
    offset: int = 0           # byte offset of the first element in a source row
    count: int = 1            # array length
    src_type: str = "<f8"     # numpy type of one source element
    path: tuple = ()          # field names from the source row to this field ( () : the row itself)
    shape: tuple = ()         # element shape in the record (count = prod(shape))

    @property
    def ulog_type(self) -> str:
        return self.type if self.count == 1 else f"{self.type}[{self.count}]"

    def ulog_keys(self) -> list[str]:
        """pyulog's column names of this field (``name`` or ``name[i]``)."""
        return [self.name] if self.count == 1 else [f"{self.name}[{j}]" for j in range(self.count)]

    def get(self, block: np.ndarray) -> np.ndarray:
        """This field's values in ``block`` (rows of the source), shape (n, count)."""
        a = block
        for name in self.path:
            a = a[name]
        return a.reshape(len(block), self.count)

    def put(self, block: np.ndarray, values: np.ndarray, n: int) -> None:
        """Write (n, count) ``values`` into the first n rows of ``block``."""
        a = block
        for name in self.path:
            a = a[name]
        a[:n] = np.asarray(values).reshape((n,) + tuple(self.shape))


@dataclass(frozen=True)
class TopicSpec:
    name: str
    doc: str
    fields: tuple
    truth: bool = False      # written only when its source holds data (simulation truth)

    def ulog_fields(self) -> list[tuple[str, str]]:
        return [(f.ulog_type, f.name) for f in self.fields]


def log_type(dtype: np.dtype) -> str:
    """The ULog type of an element of ``dtype``: its ``metadata["log"]`` hint,
    else double (floats), uint8_t (bool) or the matching integer type."""
    base = dtype.base if dtype.subdtype is not None else dtype
    hint = (base.metadata or {}).get("log")
    if hint:
        if hint not in NP_TYPES:
            raise ValueError(f"unknown ULog type {hint!r} in a dtype's log hint")
        return hint
    if base.kind == "f":
        return "double"
    if base.kind == "b":
        return "uint8_t"
    for t, np_t in NP_TYPES.items():
        if np.dtype(np_t) == base.newbyteorder("<"):
            return t
    raise ValueError(f"no ULog type for {base}")


def record_fields(dtype: np.dtype, src: str, *, prefix: str = "", offset: int = 0,
                  path: tuple = ()) -> list[Field]:
    """The fields of one record (nested sub-records flattened, see above)."""
    out: list[Field] = []
    for name in dtype.names:
        fdt, off = dtype.fields[name][:2]
        base, shape = (fdt.base, fdt.shape) if fdt.subdtype is not None else (fdt, ())
        if base.names is not None:
            if shape:
                raise ValueError(f"{name}: arrays of sub-records are not supported in a log topic")
            out += record_fields(base, src, prefix=f"{prefix}{name}_", offset=offset + off, path=path + (name,))
            continue
        count = int(np.prod(shape)) if shape else 1
        out.append(Field(log_type(fdt), prefix + name, src, offset + off, count, base.str, path + (name,), shape))
    return out


def group_topics(dtype: np.dtype, src: str, *, prefix: str = "", names: dict | None = None,
                 docs: dict | None = None, truth: bool = False) -> tuple[TopicSpec, ...]:
    """One topic per top-level group of ``dtype`` (each a sub-record), named
    ``prefix + names.get(group, group)``."""
    names, docs = names or {}, docs or {}
    topics = []
    for g in dtype.names:
        gdt, off = dtype.fields[g][:2]
        if gdt.names is None:
            raise ValueError(f"{g}: every top-level field must be a group (a sub-record) to make topics")
        topic = prefix + names.get(g, g)
        topics.append(TopicSpec(topic, docs.get(topic, ""), tuple(record_fields(gdt, src, offset=off, path=(g,))),
                                truth=truth))
    return tuple(topics)


def plain_field(name: str, src: str, src_dtype, type: str | None = None) -> Field:
    """A field that is a whole plain (non-structured) 1-D array, e.g. time."""
    dt = np.dtype(src_dtype)
    return Field(type or log_type(dt), name, src, 0, 1, dt.str)


def dtype_from_topics(topics: dict[str, list[tuple[str, int, str]]], *, prefix: str = "") -> np.dtype | None:
    """The inverse of :func:`group_topics` for one-level groups: a structured
    dtype from ``{topic: [(field, count, ulog type), ...]}`` (the topics
    starting with ``prefix``; float64 in memory, the ULog type as log hint).
    None if there is no such topic."""
    groups = []
    for topic, fields in topics.items():
        if not topic.startswith(prefix):
            continue
        sub = []
        for name, count, t in fields:
            el = np.dtype("f8") if t == "double" else np.dtype("f8", metadata={"log": t})
            sub.append((name, el, count) if count > 1 else (name, el))
        groups.append((topic[len(prefix):], np.dtype(sub, align=True)))
    return np.dtype(groups, align=True) if groups else None
