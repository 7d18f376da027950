"""Zenoh transport for telemetry: a never-blocking publisher and a subscriber.

Publisher hot path (``TelemetryPublisher.publish``) runs on the caller's
thread (the control loop): optional per-topic rate decimation, struct encode,
append to a bounded deque (oldest dropped and counted when full). A daemon
thread does the zenoh puts with congestion control DROP, so a slow or dead
subscriber never slows the caller, and no zenoh error ever reaches it.

zenoh hangs at interpreter exit while a callback subscriber is declared, so
every session opened here is closed by ``close()`` and, failing that, by an
``atexit`` hook.
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import json
import logging
import signal
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Callable, Iterator, Optional

import zenoh
import zenoh.handlers

from .messages import (
    MESSAGE_TYPES, TOPICS, DecodeError, Message, Status, decode, encode, key_for,
    liveliness_key, parse_key, validate_vehicle_id,
)

log = logging.getLogger("offboard.telemetry")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class TelemetryError(RuntimeError):
    """The telemetry link could not be set up (subscriber side)."""


# --------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------

def _as_list(v) -> list[str]:
    if v is None:
        return []
    if isinstance(v, str):
        return [s.strip() for s in v.split(",") if s.strip()]
    return [str(s) for s in v]


def _check_mode(mode: str) -> None:
    if mode not in ("peer", "client"):
        raise ValueError(f"telemetry mode must be 'peer' or 'client', not {mode!r}")


@dataclass
class TelemetrySettings:
    """Publisher settings (the ``[telemetry]`` config section)."""

    vehicle_id: str = "hexa1"
    mode: str = "peer"                                   # "peer" | "client"
    listen: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    enabled: bool = True
    max_rate_hz: float = 50.0                            # per topic; 0 = every sample
    topic_rate_hz: dict[str, float] = field(default_factory=dict)   # per-topic override
    queue_size: int = 1024

    def __post_init__(self):
        validate_vehicle_id(self.vehicle_id)
        _check_mode(self.mode)
        self.listen = _as_list(self.listen)
        self.connect = _as_list(self.connect)
        for topic, rate in self.topic_rate_hz.items():
            if topic not in TOPICS:
                raise ValueError(f"unknown telemetry topic {topic!r} in topic_rate_hz")
            if not rate >= 0:
                raise ValueError(f"topic_rate_hz[{topic!r}] must be >= 0")
        if not self.max_rate_hz >= 0:
            raise ValueError("max_rate_hz must be >= 0")
        if int(self.queue_size) < 1:
            raise ValueError("queue_size must be >= 1")

    def rate_for(self, topic: str) -> float:
        return float(self.topic_rate_hz.get(topic, self.max_rate_hz))


@dataclass
class SubscriberSettings:
    """Where a telemetry consumer (dashboard, echo) connects."""

    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    multicast_scouting: bool = False

    def __post_init__(self):
        _check_mode(self.mode)
        self.connect = _as_list(self.connect)
        self.listen = _as_list(self.listen)


# --------------------------------------------------------------------------
# Session helpers
# --------------------------------------------------------------------------

def make_config(mode: str, listen: list[str], connect: list[str],
                multicast_scouting: bool, open_timeout_ms: Optional[int] = None) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    if open_timeout_ms is not None:
        # a session stuck in a handshake (peer that accepts TCP but never
        # answers) delays close() by up to this long; zenoh's default is 10 s
        cfg.insert_json5("transport/unicast/open_timeout", str(int(open_timeout_ms)))
    return cfg


def _ephemeral(endpoint: str) -> str:
    """tcp/127.0.0.1:7447 -> tcp/127.0.0.1:0 (any free port on that address)."""
    base = endpoint.split("#", 1)[0].split("?", 1)[0]
    head, sep, _port = base.rpartition(":")
    return f"{head}:0" if sep and "/" in head else base


def _open_with_fallbacks(mode: str, listen: list[str], connect: list[str],
                         multicast: bool, what: str) -> tuple[zenoh.Session, list[str]]:
    """Open a session; on failure degrade instead of dying.

    - client mode with no router reachable -> peer mode (keeps retrying connect).
    - listen endpoint busy (e.g. a second vehicle process on this machine) ->
      connect to whoever holds it and listen on an ephemeral port instead, so a
      dashboard connected to the well-known port still sees this process.
    - still failing -> no listen endpoint at all.
    Raises the last error if nothing works.
    """
    attempts: list[tuple[str, list[str], list[str], Optional[int], str]] = [
        (mode, listen, connect, None, "")]
    if mode == "client":
        attempts.append(("peer", [], connect, None,
                         "no zenoh router reachable in client mode; running as a peer"))
    elif listen:
        # whoever holds the port may not speak zenoh: keep its handshake short
        busy_connect = list(dict.fromkeys(connect + [e for e in listen if e.startswith("tcp/")]))
        attempts.append(("peer", [_ephemeral(e) for e in listen], busy_connect, 1000,
                         "listen endpoint busy; joining it and listening on a free port"))
        attempts.append(("peer", [], busy_connect, 1000, "listening nowhere"))
    last: Exception | None = None
    for i, (m, lst, con, ot, note) in enumerate(attempts):
        try:
            session = zenoh.open(make_config(m, lst, con, multicast, ot))
        except Exception as e:     # zenoh.ZError, bad endpoint syntax...
            last = e
            if i + 1 < len(attempts):
                log.warning("%s: zenoh open failed (%s); %s", what, _short(e), attempts[i + 1][4])
            continue
        return session, lst
    assert last is not None
    raise last


def _short(e: BaseException) -> str:
    s = str(e).split(" at /", 1)[0]
    return s if len(s) < 300 else s[:300] + "..."


_OPEN_LINKS: "weakref.WeakSet" = weakref.WeakSet()


@atexit.register
def _close_all_at_exit() -> None:
    for link in list(_OPEN_LINKS):
        try:
            link.close()
        except Exception:
            pass


def _release(session, declared) -> None:
    """Undeclare everything declared, then close the session, ignoring
    errors: a session left open (or a callback left declared) hangs the
    interpreter at exit."""
    for obj in declared:
        if obj is not None:
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001
                pass
    if session is not None:
        try:
            session.close()
        except Exception:  # noqa: BLE001
            pass


class _WarnOnce:
    def __init__(self, what: str):
        self.what = what
        self.seen: set[str] = set()

    def __call__(self, kind: str, err: BaseException) -> None:
        if kind not in self.seen:
            self.seen.add(kind)
            log.warning("%s: %s error (%s); further ones are only counted", self.what, kind,
                        _short(err))


# --------------------------------------------------------------------------
# Publisher
# --------------------------------------------------------------------------

class TelemetryPublisher:
    """Publishes telemetry of one vehicle on ``hexa/<vehicle_id>/<topic>``.

    ``publish(msg)`` never blocks and never raises. Use as a context manager or
    call ``close()`` (idempotent).
    """

    def __init__(self, settings: Optional[TelemetrySettings] = None, **overrides):
        if settings is None:
            settings = TelemetrySettings(**overrides)
        elif overrides:
            settings = dataclasses.replace(settings, **overrides)
        self.settings = settings
        self.vehicle_id = settings.vehicle_id
        self.listen_endpoints: list[str] = []
        # counters (approximate under concurrent publishers; they are stats)
        self.enqueued = 0
        self.sent = 0
        self.decimated = 0
        self.dropped = 0
        self.errors = 0
        self._warn = _WarnOnce(f"telemetry publisher {self.vehicle_id}")
        self._q: collections.deque = collections.deque(maxlen=int(settings.queue_size))
        self._qmax = int(settings.queue_size)
        self._wake = threading.Event()
        self._stop = False
        self._closed = True        # until started
        self._lock = threading.Lock()
        self._session: Optional[zenoh.Session] = None
        self._pubs: dict[type, object] = {}
        self._token = None
        self._thread: Optional[threading.Thread] = None
        self._period = {cls: (1.0 / r if (r := settings.rate_for(cls.TOPIC)) > 0 else 0.0)
                        for cls in MESSAGE_TYPES}
        self._due = {cls: 0.0 for cls in MESSAGE_TYPES}
        if settings.enabled:
            self._start()

    # -- setup / teardown ---------------------------------------------------
    def _start(self) -> None:
        s = self.settings
        try:
            self._session, self.listen_endpoints = _open_with_fallbacks(
                s.mode, s.listen, s.connect, s.multicast_scouting,
                f"telemetry publisher {self.vehicle_id}")
            for cls in MESSAGE_TYPES:
                self._pubs[cls] = self._session.declare_publisher(
                    key_for(self.vehicle_id, cls.TOPIC),
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA,
                    express=True)
            self._token = self._session.liveliness().declare_token(liveliness_key(self.vehicle_id))
        except Exception as e:
            log.warning("telemetry publisher %s disabled: %s", self.vehicle_id, _short(e))
            self._teardown()
            return
        self._closed = False
        _OPEN_LINKS.add(self)
        self._thread = threading.Thread(target=self._run, name=f"telemetry-{self.vehicle_id}",
                                        daemon=True)
        self._thread.start()

    @property
    def active(self) -> bool:
        """True while samples actually go out (enabled, session open, not closed)."""
        return not self._closed

    def close(self) -> None:
        with self._lock:
            if self._stop:
                return
            self._stop = True
            self._closed = True
        self._wake.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._teardown()
        _OPEN_LINKS.discard(self)

    def _teardown(self) -> None:
        _release(self._session, [self._token, *self._pubs.values()])
        self._token = None
        self._pubs = {}
        self._session = None

    def __enter__(self) -> "TelemetryPublisher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- hot path -------------------------------------------------------------
    def publish(self, msg: Message, wake: bool = True) -> bool:
        """Queue one message. Returns True if queued, False if decimated,
        disabled, closed or malformed. Never raises, never blocks.
        ``wake=False``: leave the sender thread asleep (several messages of one
        instant queued, then one :meth:`wake`: one thread hand-off, not one per
        message, on the control thread's time)."""
        if self._closed:
            return False
        try:
            cls = type(msg)
            period = self._period[cls]
            if period:
                now = time.monotonic()
                due = self._due[cls]
                if now < due:
                    self.decimated += 1
                    return False
                self._due[cls] = due + period if now - due < period else now + period
            if cls is Status and not msg.vehicle_id:
                msg = dataclasses.replace(msg, vehicle_id=self.vehicle_id)
            data = encode(msg)
            q = self._q
            if len(q) >= self._qmax:
                self.dropped += 1            # deque(maxlen) drops the oldest
            q.append((cls, data))
            self.enqueued += 1
            if wake and not self._wake.is_set():
                self._wake.set()
            return True
        except Exception as e:  # malformed message: count, warn once
            self.errors += 1
            self._warn("encode", e)
            return False

    def wake(self) -> None:
        """Send what was queued with ``publish(..., wake=False)``."""
        if self._q and not self._wake.is_set():
            self._wake.set()

    # -- worker ---------------------------------------------------------------
    def _run(self) -> None:
        q, pubs, wake = self._q, self._pubs, self._wake
        while True:
            wake.wait(0.5)
            wake.clear()
            while True:
                try:
                    cls, data = q.popleft()
                except IndexError:
                    break
                try:
                    pubs[cls].put(data)
                    self.sent += 1
                except Exception as e:
                    self.errors += 1
                    self._warn("put", e)
            if self._stop:
                return

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait until the queue is empty (for tests / shutdown). True if empty."""
        end = time.monotonic() + timeout
        while self._q and time.monotonic() < end and not self._closed:
            time.sleep(0.001)
        return not self._q

    def stats(self) -> dict[str, int]:
        return {"enqueued": self.enqueued, "sent": self.sent, "decimated": self.decimated,
                "dropped": self.dropped, "errors": self.errors, "queued": len(self._q)}


# --------------------------------------------------------------------------
# Subscriber
# --------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Received:
    """One decoded sample."""

    vehicle_id: str
    topic: str
    msg: Message
    rx_time: float          # time.time() at reception

    @property
    def key(self) -> str:
        return key_for(self.vehicle_id, self.topic)


def valid_key(key: str) -> str:
    """The key expression, canonical; ValueError naming it if zenoh rejects it."""
    try:
        return str(zenoh.KeyExpr(key))
    except Exception as e:
        raise ValueError(f"invalid key expression {key!r}: {_short(e)}") from None


class TelemetrySubscriber:
    """Receives and decodes telemetry matching ``key`` (default ``hexa/**``).

    Delivery: to ``callback(Received)`` on the subscriber's reader thread, or,
    without a callback, by iterating / ``get(timeout)``. Samples wait in
    zenoh ring channels read by daemon threads (no zenoh Python-callback
    threads: those are non-daemon and would keep the interpreter from exiting),
    so a slow consumer loses the oldest samples instead of stalling the link.
    Malformed samples are counted in ``bad_packets`` and skipped. Live
    vehicles come from liveliness tokens: ``vehicles()``; ``on_vehicle(id,
    alive)`` is called on changes.
    """

    def __init__(self, settings: Optional[SubscriberSettings] = None, *,
                 key: str = "hexa/**",
                 callback: Optional[Callable[[Received], None]] = None,
                 on_vehicle: Optional[Callable[[str, bool], None]] = None,
                 queue_size: int = 4096, **overrides):
        if settings is None:
            settings = SubscriberSettings(**overrides)
        elif overrides:
            settings = dataclasses.replace(settings, **overrides)
        self.settings = settings
        self.key = valid_key(key)
        self.received = 0
        self.bad_packets = 0
        self.unknown = 0
        self.dropped = 0            # iterator mode: consumer too slow, oldest dropped
        self.callback_errors = 0
        self._warn = _WarnOnce("telemetry subscriber")
        self._callback = callback
        self._on_vehicle = on_vehicle
        self._q: collections.deque = collections.deque(maxlen=int(queue_size))
        self._cond = threading.Condition()
        self._vehicles: set[str] = set()
        self._vlock = threading.Lock()
        self._closed = False
        self._session = None
        self._subs: list = []
        self._threads: list[threading.Thread] = []
        try:
            self._session, _ = _open_with_fallbacks(
                settings.mode, settings.listen, settings.connect, settings.multicast_scouting,
                "telemetry subscriber")
        except Exception as e:
            raise TelemetryError(f"cannot open zenoh session: {_short(e)}") from None
        _OPEN_LINKS.add(self)
        try:
            ring = zenoh.handlers.RingChannel
            lsub = self._session.liveliness().declare_subscriber("hexa/*", ring(256), history=True)
            self._subs.append(lsub)
            self._spawn(lsub.handler, self._on_liveliness, "telemetry-liveliness")
            sub = self._session.declare_subscriber(self.key, ring(int(queue_size)))
            self._subs.append(sub)
            self._spawn(sub.handler, self._on_sample, "telemetry-reader")
        except Exception as e:
            self.close()
            raise TelemetryError(f"cannot subscribe to {key!r}: {_short(e)}") from None

    def _spawn(self, handler, fn, name: str) -> None:
        def run():
            while True:
                try:
                    zs = handler.recv()      # raises once the subscriber is undeclared
                except Exception:
                    return
                if self._closed:
                    return
                fn(zs)
        t = threading.Thread(target=run, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # -- reader threads (short, never raise) -----------------------------------
    def _on_sample(self, zs) -> None:
        try:
            if zs.kind != zenoh.SampleKind.PUT:
                return
            vid, topic = parse_key(str(zs.key_expr))
            if topic not in TOPICS:
                self.unknown += 1
                return
            msg = decode(topic, zs.payload.to_bytes())
        except DecodeError as e:
            self.bad_packets += 1
            self._warn("decode", e)
            return
        except Exception as e:
            self.bad_packets += 1
            self._warn("sample", e)
            return
        item = Received(vid, topic, msg, time.time())
        self.received += 1
        if self._callback is not None:
            try:
                self._callback(item)
            except Exception as e:
                self.callback_errors += 1
                self._warn("callback", e)
            return
        with self._cond:
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append(item)
            self._cond.notify()

    def _on_liveliness(self, zs) -> None:
        try:
            parts = str(zs.key_expr).split("/")
            if len(parts) != 2:
                return
            vid = parts[1]
            alive = zs.kind == zenoh.SampleKind.PUT
            with self._vlock:
                changed = (vid not in self._vehicles) if alive else (vid in self._vehicles)
                (self._vehicles.add if alive else self._vehicles.discard)(vid)
            if changed and self._on_vehicle is not None:
                self._on_vehicle(vid, alive)
        except Exception as e:
            self._warn("liveliness", e)

    # -- consumer side ---------------------------------------------------------
    def vehicles(self) -> list[str]:
        """Vehicle ids with a live liveliness token, sorted."""
        with self._vlock:
            return sorted(self._vehicles)

    def get(self, timeout: Optional[float] = None) -> Optional[Received]:
        """Next sample (iterator mode), or None after ``timeout`` s or once closed."""
        end = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._q:
                if self._closed:
                    return None
                remaining = 0.2 if end is None else min(0.2, end - time.monotonic())
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)    # short waits keep Ctrl-C responsive
            return self._q.popleft()

    def __iter__(self) -> Iterator[Received]:
        while True:
            item = self.get()
            if item is None:
                return
            yield item

    def stats(self) -> dict[str, int]:
        return {"received": self.received, "bad_packets": self.bad_packets,
                "unknown": self.unknown, "dropped": self.dropped,
                "callback_errors": self.callback_errors, "queued": len(self._q)}

    # -- teardown ----------------------------------------------------------------
    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        _release(self._session, self._subs)
        self._subs = []
        self._session = None
        me = threading.current_thread()
        for t in self._threads:
            if t is not me:
                t.join(timeout=2.0)
        _OPEN_LINKS.discard(self)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "TelemetrySubscriber":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def close_ignoring_sigint(obj) -> None:
    """``obj.close()`` with a second Ctrl-C ignored meanwhile, so that closing
    a zenoh session on the way out never ends in a traceback or a hang."""
    old = None
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except (ValueError, OSError):    # not the main thread
        pass
    try:
        obj.close()
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
