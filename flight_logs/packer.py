"""Rows of structured arrays -> ULog 'D' messages, one compiled call per batch.

``RowPacker(specs, ulog_topics, sources, capacity)`` plans, once, where every
element of every field of every topic comes from (source array, byte offset
in its row, element type) and where it goes in the packed line (one 'D'
message per topic per row, interleaved row by row, headers preset).
``pack(arrays, a, b)`` then fills rows [a, b) of the given arrays (same order
as ``sources``; structured or plain 1-D, any row size) in one numba call:
the arrays are read as raw bytes, so the packer knows no record by name.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from flight_logs.layout import NP_TYPES

# element kinds (source and destination)
_K_F8, _K_F4, _K_U1, _K_U4, _K_I4, _K_TS = 0, 1, 2, 3, 4, 5
_KIND = {"double": _K_F8, "float": _K_F4, "uint8_t": _K_U1, "uint32_t": _K_U4, "int32_t": _K_I4}
_SRC_KIND = {"<f8": _K_F8, "<f4": _K_F4, "|u1": _K_U1, "<u4": _K_U4, "<i4": _K_I4, "|b1": _K_U1}


@njit(cache=True, nogil=True)
def _pack_rows(raw, a, b, srcs, ts_src, plan):
    """Fill ``raw[0:b-a]`` from rows [a, b) of the byte views ``srcs``.
    ``plan``: (source, byte offset, source kind, line offset, kind) per
    element; the timestamp (µs) is the float64 seconds at byte 0 of source
    ``ts_src``.  Little-endian byte copies through 1-element views, so fields
    need no alignment (ULog is packed)."""
    f8 = np.empty(1, np.float64)
    f8b = f8.view(np.uint8)
    f4 = np.empty(1, np.float32)
    f4b = f4.view(np.uint8)
    u8 = np.empty(1, np.uint64)
    u8b = u8.view(np.uint8)
    u4 = np.empty(1, np.uint32)
    u4b = u4.view(np.uint8)
    i4 = np.empty(1, np.int32)
    i4b = i4.view(np.uint8)
    for r in range(b - a):
        i = a + r
        line = raw[r]
        tsrow = srcs[ts_src][i]
        for j in range(8):
            f8b[j] = tsrow[j]
        u8[0] = np.uint64(np.rint(f8[0] * 1e6))
        for k in range(plan.shape[0]):
            off = plan[k, 3]
            kind = plan[k, 4]
            if kind == _K_TS:
                for j in range(8):
                    line[off + j] = u8b[j]
                continue
            row = srcs[plan[k, 0]][i]
            so = plan[k, 1]
            sk = plan[k, 2]
            if sk == _K_F8:
                for j in range(8):
                    f8b[j] = row[so + j]
                v = f8[0]
            elif sk == _K_F4:
                for j in range(4):
                    f4b[j] = row[so + j]
                v = np.float64(f4[0])
            elif sk == _K_I4:
                for j in range(4):
                    i4b[j] = row[so + j]
                v = np.float64(i4[0])
            elif sk == _K_U4:
                for j in range(4):
                    u4b[j] = row[so + j]
                v = np.float64(u4[0])
            else:
                v = np.float64(row[so])
            if kind == _K_F8:
                f8[0] = v
                for j in range(8):
                    line[off + j] = f8b[j]
            elif kind == _K_F4:
                f4[0] = v
                for j in range(4):
                    line[off + j] = f4b[j]
            elif kind == _K_U1:
                line[off] = np.uint8(v) if v >= 0.0 and v < 256.0 else np.uint8(0)
            elif kind == _K_I4:
                i4[0] = np.int32(v) if v >= -2147483648.0 and v < 2147483648.0 else np.int32(0)
                for j in range(4):
                    line[off + j] = i4b[j]
            else:
                u4[0] = np.uint32(v) if v >= 0.0 and v < 4294967296.0 else np.uint32(0)
                for j in range(4):
                    line[off + j] = u4b[j]


def _bytes(a: np.ndarray) -> np.ndarray:
    """A C-contiguous 1-D array as (rows, row bytes) uint8, no copy."""
    a = np.ascontiguousarray(a)
    return a.view(np.uint8).reshape(a.shape[0], a.dtype.itemsize)


class RowPacker:
    """See the module docstring.  ``ulog_topics``: the writer's topic handles
    (their ``_head`` is the 'D' message header); ``timestamp``: the source
    holding flight time in float64 seconds."""

    def __init__(self, specs, ulog_topics, sources: tuple[str, ...], capacity: int, timestamp: str = "t"):
        self.sources = tuple(sources)
        index = {name: k for k, name in enumerate(self.sources)}
        self.ts_src = index[timestamp]
        self.heads = []        # (offset, header bytes: uint16 size, 'D', uint16 msg_id)
        plan = []
        off = 0
        for spec, topic in zip(specs, ulog_topics):
            self.heads.append((off, topic._head))
            off += len(topic._head)
            plan.append((0, 0, 0, off, _K_TS))
            off += 8
            for f in spec.fields:
                kind = _KIND[f.type]
                size = np.dtype(NP_TYPES[f.type]).itemsize
                sk = _SRC_KIND[np.dtype(f.src_type).newbyteorder("<").str if np.dtype(f.src_type).itemsize > 1
                               else np.dtype(f.src_type).str]
                step = np.dtype(f.src_type).itemsize
                for j in range(f.count):
                    plan.append((index[f.src], f.offset + j * step, sk, off, kind))
                    off += size
        self.itemsize = off
        self.plan = np.asarray(plan, np.int64).reshape(-1, 5)
        self._alloc(capacity)
        # the byte views of the last arrays packed (a batch after batch: the
        # same arrays); a structured dtype's view costs numpy a Python walk
        # of its fields, ~25 us each
        self._srcs: tuple = ()
        self._views: tuple = ()

    def _alloc(self, capacity: int) -> None:
        self.raw = np.zeros((capacity, self.itemsize), np.uint8)
        for off, head in self.heads:
            self.raw[:, off:off + len(head)] = np.frombuffer(head, np.uint8)

    def pack(self, arrays, a: int, b: int) -> bytes:
        """The packed bytes of rows [a, b) of ``arrays`` (in ``sources`` order)."""
        n = b - a
        if n > self.raw.shape[0]:
            self._alloc(max(n, 2 * self.raw.shape[0]))
        _pack_rows(self.raw, a, b, self._byte_views(arrays), self.ts_src, self.plan)
        return self.raw[:n].tobytes()

    def _byte_views(self, arrays) -> tuple:
        """The arrays as (rows, row bytes) views, made again only for other
        arrays; a non-contiguous array is copied (then never kept: the copy
        would not see later rows)."""
        srcs = self._srcs
        if len(arrays) == len(srcs) and all(x is y for x, y in zip(arrays, srcs)):
            return self._views
        views = tuple(_bytes(x) for x in arrays)
        if all(x.flags.c_contiguous for x in arrays):
            self._srcs, self._views = tuple(arrays), views
        else:
            self._srcs, self._views = (), ()
        return views
