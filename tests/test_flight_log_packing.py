"""The flight log's packer keeps the byte views of the record it packs batch
after batch (numpy walks a structured dtype's fields in Python for each
view); the bytes are those a fresh packer gives, whatever happens to the
record between batches."""
from __future__ import annotations

import numpy as np

from flight_logs.packer import RowPacker
from flight_logs.ulog import ULogWriter
from offboard.flight import FlightRecord
from offboard.flightlog import topics as layout
from sitl.world import TRUTH


def _packer(tmp_path, name):
    w = ULogWriter(tmp_path / f"{name}.ulg")
    specs = layout.row_topics(TRUTH)
    topics = [w.add_topic(s.name, s.ulog_fields()) for s in specs]
    return RowPacker(specs, topics, layout.SOURCES, 8)


def _record(n, cap, seed):
    rng = np.random.default_rng(seed)
    rec = FlightRecord(TRUTH, capacity=cap)
    for name in FlightRecord.BLOCKS:
        a = getattr(rec, name)
        raw = a.view(np.uint8).reshape(cap, -1)
        if a.dtype.names is None and a.dtype.kind == "i":
            a[:] = rng.integers(0, 5, cap)
        else:                                   # every float a random finite value (bytes of float64s)
            raw[:] = np.ascontiguousarray(rng.normal(0, 3, (cap, raw.shape[1] // 8))).view(np.uint8)
    rec.t[:] = np.arange(cap) * 0.004
    rec.n = n
    return rec


def _arrays(rec):
    return [getattr(rec, name) for name in layout.SOURCES]


def test_packing_batch_after_batch_gives_the_bytes_of_a_fresh_packer_through_edits_regrowth_and_strides(tmp_path):
    kept = _packer(tmp_path, "kept")
    rec = _record(40, 64, 1)
    for a in range(0, 40, 8):                               # batch after batch: the views are kept
        assert kept.pack(_arrays(rec), a, a + 8) == _packer(tmp_path, f"f{a}").pack(_arrays(rec), a, a + 8)
    assert kept._srcs and all(x is y for x, y in zip(kept._srcs, _arrays(rec)))
    rec.out[33] = _record(64, 64, 2).out[5]                 # a row written after it was packed
    rec.truth["energy"][34] = _record(64, 64, 3).truth["energy"][7]
    rec.t[35] = 99.0
    assert kept.pack(_arrays(rec), 32, 40) == _packer(tmp_path, "edit").pack(_arrays(rec), 32, 40)
    rec.n = 64
    rec._alloc(128)                                         # the record regrown: new arrays
    rec.meas[70] = rec.meas[3]
    assert kept.pack(_arrays(rec), 60, 72) == _packer(tmp_path, "grown").pack(_arrays(rec), 60, 72)
    strided = [x[::2] for x in _arrays(rec)]                # not contiguous: copied, never kept
    assert kept.pack(strided, 0, 8) == _packer(tmp_path, "strided").pack(strided, 0, 8)
    strided[2][1] = rec.meas[9]
    assert kept.pack(strided, 0, 8) == _packer(tmp_path, "strided2").pack(strided, 0, 8)
    assert kept._srcs == ()
