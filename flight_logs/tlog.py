"""MAVLink telemetry log (.tlog) writer, as written by QGroundControl/MAVProxy.

Each record is the receive time as a big-endian uint64 of unix µs followed by
one raw MAVLink packet; pymavlink's ``mavutil.mavlink_connection(path)`` and
the usual tools read it back. MAVLink framing is self-delimiting, so a file cut
mid-record (crash, full disk) still reads up to the cut.

Threading, crash safety, error handling and statistics are those of the ULog
writer (:class:`flight_logs.ulog.BackgroundFileWriter`): ``write`` only
appends to a buffer, a daemon thread writes and flushes at least every
``flush_interval_s``, I/O failures give one warning and are counted, never
raised.
"""
from __future__ import annotations

import os
import struct
import time
from typing import Callable

from flight_logs.ulog import BackgroundFileWriter

__all__ = ["TLogWriter"]

_TIME = struct.Struct(">Q")


class TLogWriter(BackgroundFileWriter):
    """Append MAVLink packets to a .tlog file; starts writing on construction."""

    def __init__(self, path: str | os.PathLike, *, flush_interval_s: float = 0.25,
                 on_warning: Callable[[str], None] | None = None,
                 max_buffer_bytes: int = 8 << 20) -> None:
        super().__init__(path, flush_interval_s=flush_interval_s,
                         max_buffer_bytes=max_buffer_bytes, on_warning=on_warning)
        self._start_thread(b"")

    def write(self, packet: bytes | bytearray | memoryview,
              unix_time_us: int | None = None) -> None:
        """Log one raw MAVLink packet, stamped ``unix_time_us`` (default: now).

        Never raises for bad input or I/O problems; a bad timestamp or a
        non-bytes packet is counted in ``stats["records_rejected"]``.
        """
        if unix_time_us is None:
            unix_time_us = time.time_ns() // 1000
        try:
            # join accepts any bytes-like packet, and refuses str/int (bytes(5) would not)
            record = b"".join((_TIME.pack(unix_time_us), packet))
        except (struct.error, TypeError) as e:
            self._reject("tlog record", e)
            return
        self._append(record, unix_time_us)
