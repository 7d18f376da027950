"""Streaming, crash-safe ULog writer (PX4's flight log format).

Format: https://docs.px4.io/main/en/dev_log/ulog_file_format.html
(little endian, packed; every message is ``uint16 msg_size, uint8 msg_type,
payload``, where ``msg_size`` counts the payload only).

What this module promises, and why:

* The caller's thread only packs a record with a precompiled
  :class:`struct.Struct` and appends it to an in-memory list (about 1 µs per
  record). All file I/O (opening, writing, flushing) happens on one daemon
  thread, so a slow or failing disk can never stall a control loop.
* Crash safety: the writer thread hands the bytes to the OS (``flush``, no
  ``fsync``: a process crash does not lose what the kernel already holds) at
  least every ``flush_interval_s``, each batch led by a ULog sync message
  ('S') so a reader can resync after a damaged region. A file cut anywhere
  after its 16-byte header (SIGKILL, power loss, full disk) still opens in
  pyulog with every complete record before the cut.
* Failures never raise into the caller: an unwritable path or a write error
  (ENOSPC...) produces ONE warning through ``on_warning`` and from then on
  records are accepted, dropped and counted (see :attr:`stats`).
* Bounded memory: if the writer thread cannot keep up, records beyond
  ``max_buffer_bytes`` are dropped and counted, and a ULog dropout message
  ('O') marks the gap in the file, as PX4's logger does.
* ``close()`` is idempotent and bounded in time; writers still open at
  interpreter exit are closed (flushed) by an ``atexit`` hook that also never
  waits longer than its timeout.

Layout choices (checked against pyulog 1.3): fields are packed in the order
given, without alignment padding ('_padding' fields are only needed to mimic
PX4's in-memory structs); a ``uint64_t timestamp`` field (µs) is prepended
to every topic. :class:`BackgroundFileWriter` is shared with
:mod:`flight_logs.tlog`.
"""
from __future__ import annotations

import atexit
import logging
import math
import numbers
import os
import re
import struct
import threading
import time
from typing import BinaryIO, Callable, Sequence

__all__ = ["BackgroundFileWriter", "Topic", "ULogWriter"]

_log = logging.getLogger(__name__)

_MAGIC = b"ULog\x01\x12\x35"          # file magic (7 B) ...
_VERSION = 1                          # ... followed by the format version
_SYNC_MAGIC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"
_MAX_PAYLOAD = 0xFFFF                 # msg_size is a uint16
_MAX_KEY = 0xFF                       # 'I'/'P'/'M' key length is a uint8
_FLT_MAX = 3.4028234663852886e38

#: ULog type name -> struct code. 'char' is packed as int8 because that is how
#: pyulog returns it (numpy int8); pass character codes, e.g. ``ord("a")``.
_TYPE_CODES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H",
    "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q",
    "float": "f", "double": "d", "bool": "?", "char": "b",
}
_FIELD_TYPE = re.compile(r"^([a-z0-9_]+)(?:\[([0-9]+)\])?$")
# Topic and field names end up in "name:type field;..." strings, so ':', ';',
# ' ' and '[' are reserved; PX4 uses lower_snake_case identifiers.
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# Info keys and parameter names only must not contain whitespace (the key is
# stored as "<type> <name>" and readers split at the space).
_KEY = re.compile(r"^[!-~]+$")

# syslog severities, stored as ASCII '0'..'7' in 'L' messages, as PX4 does.
_LEVELS = {
    "EMERG": 0, "EMERGENCY": 0, "ALERT": 1, "CRIT": 2, "CRITICAL": 2,
    "ERR": 3, "ERROR": 3, "WARN": 4, "WARNING": 4, "NOTICE": 5,
    "INFO": 6, "DEBUG": 7,
}
# Python logging levels, so records from the logging module can be forwarded.
_PY_LEVELS = {50: 2, 40: 3, 30: 4, 20: 6, 10: 7}

_HEAD = struct.Struct("<HB")          # message header
_LOGGED = struct.Struct("<HBBQ")      # 'L' header + level + timestamp (µs)
_DROPOUT = struct.Struct("<HBH")      # 'O' header + duration (ms)


def _msg(kind: str, payload: bytes) -> bytes:
    if len(payload) > _MAX_PAYLOAD:
        raise ValueError(f"ULog '{kind}' message too long ({len(payload)} > {_MAX_PAYLOAD} bytes)")
    return _HEAD.pack(len(payload), ord(kind)) + payload


def _check_name(kind: str, name: str, pattern: re.Pattern) -> None:
    if not isinstance(name, str) or not pattern.match(name):
        raise ValueError(f"invalid {kind} {name!r} (allowed: {pattern.pattern})")


def _open_log_file(path: str) -> BinaryIO:
    """Create parent directories and open ``path`` for writing (writer thread only)."""
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    return open(path, "wb")


class BackgroundFileWriter:
    """An append-only file whose bytes are written by a daemon thread.

    Subclasses pack records and hand them to :meth:`_append`; this class does
    the buffering, periodic flushing, failure handling, statistics and
    shutdown. ``on_warning`` (default: this module's logger) is called at most
    once per kind of problem, always from the writer thread (or from
    :meth:`close`), and exceptions it raises are swallowed.
    """

    def __init__(self, path: str | os.PathLike, *, flush_interval_s: float = 0.25,
                 max_buffer_bytes: int = 8 << 20,
                 on_warning: Callable[[str], None] | None = None) -> None:
        if not flush_interval_s > 0:
            raise ValueError("flush_interval_s must be > 0")
        if max_buffer_bytes <= 0:
            raise ValueError("max_buffer_bytes must be > 0")
        self.path = os.fspath(path)
        self._flush_interval_s = float(flush_interval_s)
        self._max_pending = int(max_buffer_bytes)
        # Wake the writer early under load: small batches keep its GIL-holding
        # bursts (the b"".join) short, which is what the caller's tail latency sees.
        self._kick_bytes = min(self._max_pending // 2, 256 << 10)
        self._on_warning = on_warning if on_warning is not None else _log.warning
        self._warned: set[str] = set()

        self._lock = threading.Lock()       # guards everything below
        self._wake = threading.Event()      # flush now (buffer filling up, or closing)
        self._buf: list[bytes] = []
        self._pending = 0                   # bytes in _buf
        self._kicked = False                # _wake already set for this batch
        self._started = False
        self._accepting = False             # started, not closing, not failed
        self._closing = False
        self._failed = False
        self._gap: list[int] | None = None  # [first, last] timestamp (µs) of dropped records
        self._first_reject = ""
        self._thread: threading.Thread | None = None
        self._stats = dict.fromkeys(("records_written", "bytes_written", "records_dropped",
                                     "records_rejected", "write_errors"), 0)

    # -- hooks for subclasses -------------------------------------------------
    def _batch_prefix(self) -> bytes:
        """Bytes written before each batch of records (ULog: a sync message)."""
        return b""

    def _gap_record(self, first_us: int, last_us: int) -> bytes:
        """Bytes marking records dropped for lack of buffer space (ULog: 'O')."""
        return b""

    # -- caller's thread -------------------------------------------------------
    def _start_thread(self, preamble: bytes) -> None:
        with self._lock:
            if self._started:
                raise RuntimeError("writer already started")
            if self._closing:
                raise RuntimeError("writer is closed")
            self._started = self._accepting = True
        self._thread = threading.Thread(target=self._run, args=(preamble,),
                                        name=f"log-writer:{os.path.basename(self.path)}",
                                        daemon=True)
        self._thread.start()
        _OPEN_WRITERS.add(self)

    def _append(self, record: bytes, timestamp_us: int) -> None:
        """Queue one record (hot path: no I/O, never blocks on the disk)."""
        with self._lock:
            if self._accepting and self._pending + len(record) <= self._max_pending:
                self._buf.append(record)
                self._pending += len(record)
                if self._pending > self._kick_bytes and not self._kicked:
                    self._kicked = True
                    self._wake.set()
                return
            if not self._started:
                raise RuntimeError("call start() before writing records")
            self._stats["records_dropped"] += 1
            if self._accepting:             # buffer full, not failed/closed
                if self._gap is None:
                    self._gap = [timestamp_us, timestamp_us]
                else:
                    self._gap[1] = timestamp_us

    def _reject(self, what: str, error: Exception) -> None:
        """Count a record whose values could not be packed (warned once)."""
        with self._lock:
            self._stats["records_rejected"] += 1
            if not self._first_reject:
                self._first_reject = f"{what}: {error}"

    @property
    def stats(self) -> dict:
        """Counters: records_written, bytes_written (incl. headers), records_dropped
        (buffer full, I/O failure or after close), records_rejected (values that
        do not fit the topic), write_errors."""
        with self._lock:
            return dict(self._stats)

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush what is queued and close the file; waits at most ``timeout_s``.

        Idempotent; records written afterwards are dropped and counted.
        """
        with self._lock:
            self._closing = True
            self._accepting = False
        self._wake.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)
            if thread.is_alive():
                self._warn("close", f"{self.path}: log writer still busy after {timeout_s} s; "
                                    "the end of the log may be missing")
        _OPEN_WRITERS.discard(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- writer thread ---------------------------------------------------------
    def _warn(self, kind: str, message: str) -> None:
        if kind in self._warned:
            return
        self._warned.add(kind)
        try:
            self._on_warning(message)
        except Exception:  # a broken callback must not kill the writer thread
            pass

    def _fail(self, message: str) -> None:
        with self._lock:
            self._failed = True
            self._accepting = False
            self._stats["write_errors"] += 1
        self._warn("io", f"{message}; log records are being dropped from now on")

    def _take_batch(self) -> tuple[list[bytes], list[int] | None, bool]:
        with self._lock:
            batch, self._buf = self._buf, []
            gap, self._gap = self._gap, None
            self._pending = 0
            self._kicked = False
            if self._failed:
                self._stats["records_dropped"] += len(batch)
            return batch, gap, self._closing

    def _write(self, f: BinaryIO, data: bytes, n_records: int) -> bool:
        try:
            f.write(data)
            f.flush()
        except Exception as e:  # OSError (ENOSPC, EIO...) or a broken file object
            self._fail(f"cannot write log file {self.path}: {e!r}")
            with self._lock:
                self._stats["records_dropped"] += n_records
            return False
        with self._lock:
            self._stats["records_written"] += n_records
            self._stats["bytes_written"] += len(data)
        return True

    def _run(self, preamble: bytes) -> None:
        f = None
        try:
            f = _open_log_file(self.path)
        except Exception as e:  # OSError, or ValueError for e.g. a NUL in the path
            self._fail(f"cannot open log file {self.path}: {e!r}")
        try:
            ok = f is not None and self._write(f, preamble, 0)
            closing = False
            while not closing:   # after a failure, keep discarding until closed
                self._wake.wait(self._flush_interval_s)
                self._wake.clear()
                batch, gap, closing = self._take_batch()
                if self._first_reject:
                    self._warn("reject", f"{self.path}: rejected a record ({self._first_reject})")
                if gap is not None:
                    self._warn("overflow", f"{self.path}: log writer cannot keep up, "
                                           "records are being dropped")
                if ok and (batch or gap):
                    data = b"".join([self._batch_prefix(), *batch,
                                     self._gap_record(*gap) if gap else b""])
                    ok = self._write(f, data, len(batch))
        except Exception as e:  # a bug here must not leave callers filling the buffer
            self._fail(f"log writer thread for {self.path} crashed: {e!r}")
        finally:
            if f is not None:
                try:
                    f.close()
                except Exception:
                    pass


_OPEN_WRITERS: set[BackgroundFileWriter] = set()


@atexit.register
def _close_open_writers(timeout_s: float = 2.0) -> None:
    """Flush writers still open at interpreter exit, ``timeout_s`` in total."""
    deadline = time.monotonic() + timeout_s
    for writer in list(_OPEN_WRITERS):
        writer.close(max(0.0, deadline - time.monotonic()))


class Topic:
    """A logged topic instance, returned by :meth:`ULogWriter.add_topic`.

    ``fields`` includes the automatic ``("uint64_t", "timestamp")``;
    ``n_values`` is how many values :meth:`ULogWriter.write` expects
    (arrays expanded, timestamp excluded); ``record_bytes`` is the size of one
    record in the file (with its 5-byte message header), to budget log rates.
    """

    __slots__ = ("name", "multi_id", "msg_id", "fields", "n_values", "record_bytes",
                 "_codes", "_head", "_pack")

    def __init__(self, name: str, multi_id: int, msg_id: int,
                 fields: tuple[tuple[str, str], ...], codes: str) -> None:
        self.name, self.multi_id, self.msg_id, self.fields = name, multi_id, msg_id, fields
        self.n_values, self._codes = len(codes), codes
        body = struct.Struct("<Q" + codes)
        if 2 + body.size > _MAX_PAYLOAD:
            raise ValueError(f"topic {name!r} is too large for ULog ({body.size} bytes)")
        self._head = struct.pack("<HBH", 2 + body.size, ord("D"), msg_id)
        self.record_bytes = len(self._head) + body.size
        self._pack = struct.Struct("<5sQ" + codes).pack

    @property
    def format(self) -> str:
        """The ULog 'F' definition, e.g. ``"imu:uint64_t timestamp;float[3] acc;"``."""
        return _format(self.name, self.fields)

    def _pack_saturated(self, timestamp_us: int, values: Sequence[float]) -> bytes:
        """Slow path for finite values beyond float32 range (a diverging state is
        worth logging): store them as +-inf, as a C cast would."""
        values = [math.copysign(math.inf, v) if code == "f" and abs(v) > _FLT_MAX else v
                  for code, v in zip(self._codes, values)]
        return self._pack(self._head, timestamp_us, *values)

    def __repr__(self) -> str:
        return f"Topic({self.name!r}, multi_id={self.multi_id}, n_values={self.n_values})"


def _format(name: str, fields: Sequence[tuple[str, str]]) -> str:
    return name + ":" + "".join(f"{type_str} {field};" for type_str, field in fields)


def _info_payload(key: str, value: str | int | float) -> bytes:
    """'I'/'P'/'M' payload: uint8 key_len, "<type> <key>", value."""
    if isinstance(value, str):
        raw = value.encode("utf-8")
        type_name = f"char[{len(raw)}]"
    elif isinstance(value, numbers.Integral):
        value = int(value)
        type_name = "int32_t" if -2**31 <= value < 2**31 else "int64_t"
        raw = struct.pack("<" + _TYPE_CODES[type_name], value)
    elif isinstance(value, numbers.Real):
        type_name, raw = "double", struct.pack("<d", float(value))
    else:
        raise TypeError(f"info {key!r}: value must be str, int or float, not {type(value).__name__}")
    return _keyed(type_name, key, raw)


def _keyed(type_name: str, key: str, raw: bytes) -> bytes:
    _check_name("key", key, _KEY)
    type_key = f"{type_name} {key}".encode("ascii")
    if len(type_key) > _MAX_KEY:
        raise ValueError(f"key {key!r} too long for ULog ('{type_name} {key}' > {_MAX_KEY} bytes)")
    return bytes([len(type_key)]) + type_key + raw


def _param_payload(name: str, value: int | float) -> bytes:
    """PX4 parameters are int32_t or float; bools count as ints."""
    if isinstance(value, numbers.Integral):
        if not -2**31 <= int(value) < 2**31:
            raise ValueError(f"parameter {name!r}: {value} does not fit int32_t")
        type_name, raw = "int32_t", struct.pack("<i", int(value))
    elif isinstance(value, numbers.Real):
        type_name, raw = "float", struct.pack("<f", float(value))
    else:
        raise TypeError(f"parameter {name!r}: value must be int or float")
    return _keyed(type_name, name, raw)


def _level_code(level: int | str) -> int:
    """syslog int (0..7), Python logging level (10..50) or PX4-style name."""
    if isinstance(level, str):
        code = _LEVELS.get(level.upper())
    elif isinstance(level, int):
        code = level if 0 <= level <= 7 else _PY_LEVELS.get(level)
    else:
        code = None
    if code is None:
        raise ValueError(f"unknown log level {level!r}")
    return ord("0") + code


class ULogWriter(BackgroundFileWriter):
    """Write a ULog file as the flight goes.

    Declare everything first (:meth:`add_info`, :meth:`add_parameter`,
    :meth:`add_topic`), then :meth:`start` and stream with :meth:`write` /
    :meth:`log`; :meth:`close` (or ``with``) at the end. Timestamps are µs on
    the caller's clock; the header's ``start_timestamp_us`` should be on the
    same clock. ``write``, ``log`` and ``parameter_changed`` are thread-safe.

    ``flush_interval_s``: longest time (s) records stay in memory, i.e. the
    most a crash can lose. ``max_buffer_bytes``: memory bound of the queue.
    ``on_warning(message)``: told once per kind of trouble (I/O failure,
    overflow, rejected record); default: ``logging`` warning.
    Setup mistakes (bad names or types, definitions after start) raise;
    nothing raises once started.
    """

    def __init__(self, path: str | os.PathLike, *, start_timestamp_us: int = 0,
                 flush_interval_s: float = 0.25,
                 on_warning: Callable[[str], None] | None = None,
                 max_buffer_bytes: int = 8 << 20) -> None:
        super().__init__(path, flush_interval_s=flush_interval_s,
                         max_buffer_bytes=max_buffer_bytes, on_warning=on_warning)
        self._header = _MAGIC + bytes([_VERSION]) + struct.pack("<Q", start_timestamp_us)
        self._definitions: list[bytes] = []          # 'I', 'M' and 'P' messages
        self._formats: dict[str, tuple] = {}         # topic name -> fields
        self._topics: dict[tuple[str, int], Topic] = {}

    def _check_not_started(self) -> None:
        if self._started or self._closing:
            raise RuntimeError("definitions must be added before start()")

    def add_info(self, key: str, value: str | int | float) -> None:
        """Info message ('I'), e.g. "sys_name", "ver_sw". str -> char[n],
        int -> int32_t (int64_t if larger), float -> double."""
        self._check_not_started()
        self._definitions.append(_msg("I", _info_payload(key, value)))

    def add_info_multiple(self, key: str, text: str, chunk_chars: int = 15000) -> None:
        """Long text (e.g. a scenario file) as 'M' messages: chunks of at most
        ``chunk_chars`` characters (<= 60 kB in UTF-8) flagged as continued, so
        readers join them back. pyulog lists them in ``msg_info_multiple_dict``."""
        self._check_not_started()
        chunks = [text[i:i + chunk_chars] for i in range(0, len(text), chunk_chars)] or [""]
        for i, chunk in enumerate(chunks):
            is_continued = bytes([i > 0])
            self._definitions.append(_msg("M", is_continued + _info_payload(key, chunk)))

    def add_parameter(self, name: str, value: int | float) -> None:
        """Initial parameter value ('P'): int -> int32_t, float -> float.

        Names are kept as given; PX4 itself limits them to 16 characters (the
        MAVLink PARAM_ID size), the format to 247 bytes ("int32_t " + name).
        """
        self._check_not_started()
        self._definitions.append(_msg("P", _param_payload(name, value)))

    def add_topic(self, name: str, fields: Sequence[tuple[str, str]],
                  multi_id: int = 0) -> Topic:
        """Declare a topic instance. ``fields`` are ``(type, name)`` pairs, types
        as in C ("float", "uint8_t"...) or fixed arrays ("float[6]"). All
        instances (``multi_id`` 0..255) of a name must have the same fields."""
        self._check_not_started()
        _check_name("topic name", name, _IDENTIFIER)
        if not 0 <= multi_id <= 255:
            raise ValueError("multi_id must be in 0..255")
        if (name, multi_id) in self._topics:
            raise ValueError(f"topic {name!r} multi_id {multi_id} already added")
        all_fields = (("uint64_t", "timestamp"), *((str(t), str(n)) for t, n in fields))
        codes = []
        seen = set()
        for type_str, field in all_fields[1:]:
            _check_name("field name", field, _IDENTIFIER)
            if field in seen or field == "timestamp":
                raise ValueError(f"topic {name!r}: duplicate or reserved field {field!r}")
            seen.add(field)
            m = _FIELD_TYPE.match(type_str)
            count = int(m.group(2) or 1) if m else 0
            if not m or m.group(1) not in _TYPE_CODES or count < 1:
                raise ValueError(f"topic {name!r}: unsupported field type {type_str!r}")
            codes.append(_TYPE_CODES[m.group(1)] * count)
        if self._formats.get(name, all_fields) != all_fields:
            raise ValueError(f"topic {name!r}: every multi_id must have the same fields")
        topic = Topic(name, multi_id, len(self._topics), all_fields, "".join(codes))
        self._formats[name] = all_fields
        self._topics[(name, multi_id)] = topic
        return topic

    def start(self) -> None:
        """Queue header, flag bits, formats, info, parameters and subscriptions
        (in the order readers require), then start the writer thread."""
        flag_bits = _msg("B", bytes(16) + bytes(24))  # no flags, no appended data
        formats = [_msg("F", _format(name, fields).encode("ascii"))
                   for name, fields in self._formats.items()]
        subscriptions = [_msg("A", struct.pack("<BH", t.multi_id, t.msg_id) + t.name.encode())
                         for t in self._topics.values()]
        self._start_thread(b"".join([self._header, flag_bits, *formats,
                                     *self._definitions, *subscriptions]))

    def write(self, topic: Topic, timestamp_us: int, values: Sequence[float]) -> None:
        """Log one sample: ``values`` flattened in field order (arrays expanded,
        timestamp excluded). Never raises for bad values or I/O problems:
        records that do not fit the topic (count, integer range, type) are
        counted in ``records_rejected``; finite floats beyond float32 range are
        stored as +-inf. Lists/tuples are fastest (``ndarray.tolist()``)."""
        try:
            try:
                record = topic._pack(topic._head, timestamp_us, *values)
            except OverflowError:
                record = topic._pack_saturated(timestamp_us, values)
        except (struct.error, TypeError, ValueError, OverflowError) as e:
            self._reject(f"topic {topic.name!r} takes {topic.n_values} values", e)
            return
        self._append(record, timestamp_us)

    def log(self, level: int | str, text: str, timestamp_us: int) -> None:
        """Logged string ('L'), like PX4_INFO/PX4_ERR: level 'ERR', 'WARNING',
        'INFO', 'DEBUG'... or a syslog (0..7) / Python logging int. An unknown
        level or bad timestamp counts as a rejected record."""
        raw = str(text).encode("utf-8", "replace")[:_MAX_PAYLOAD - 9]
        raw = raw.decode("utf-8", "ignore").encode("utf-8")   # never cut a character
        try:
            record = _LOGGED.pack(9 + len(raw), ord("L"), _level_code(level), timestamp_us) + raw
        except (struct.error, ValueError) as e:
            self._reject("log", e)
            return
        self._append(record, timestamp_us)

    def parameter_changed(self, name: str, value: int | float, timestamp_us: int) -> None:
        """Parameter change ('P' in the data section). ULog stores no time with
        it: readers date it by the latest data record before it, so write it
        right after the records of ``timestamp_us``."""
        try:
            record = _msg("P", _param_payload(name, value))
        except (TypeError, ValueError) as e:
            self._reject("parameter_changed", e)
            return
        self._append(record, timestamp_us)

    def _batch_prefix(self) -> bytes:
        return _SYNC_RECORD

    def _gap_record(self, first_us: int, last_us: int) -> bytes:
        duration_ms = min(max((last_us - first_us) // 1000, 1), 0xFFFF)
        return _DROPOUT.pack(2, ord("O"), duration_ms)


_SYNC_RECORD = _msg("S", _SYNC_MAGIC)
