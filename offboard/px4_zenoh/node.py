"""One zenoh session speaking PX4's bridge protocol (layer 2, I/O).

A :class:`ZenohNode` is what PX4's zenoh module is on one side of the link
and what the offboard app is on the other: a session, one publisher per
topic (each sample carries the 33-byte rmw_zenoh attachment with its own
sequence number and GID), one subscriber per topic, and the rmw_zenoh
liveliness tokens (a node token and one MP/MS token per topic) so ROS 2 tools
see the graph.

Samples arrive on zenoh's threads; the callback only queues them and wakes
the asyncio loop the node is attached to (``attach``), where every handler
runs: the control loop never runs on a foreign thread.  Nodes that share one
session (``share``; ``hexa sim --transport zenoh`` in lockstep) take their
samples from zenoh FIFO channels instead, polled on the loop right after
every put of the group (zenoh routes a local put into the channel before the
put returns) and every 20 ms: no thread and no GIL hand-off per sample.  Subscriptions use a
``*`` in place of the type hash, so a sample of another PX4 message version
is seen (and refused with a line naming both hashes) instead of silently
never arriving.  zenoh blocks interpreter exit while a callback subscriber is
declared: ``close()`` undeclares everything, and an ``atexit`` hook closes any
node left open.
"""
from __future__ import annotations

import atexit
import collections
import logging
import os
import time
import weakref
from typing import Callable

import zenoh

from ..telemetry.zenoh_link import _release, _short, make_config
from .messages import ATTACHMENT, GID_SIZE, TOPICS, Registry, entity_token, node_token, registry

log = logging.getLogger("hexa.px4_zenoh")

_OPEN: "weakref.WeakSet" = weakref.WeakSet()


@atexit.register
def _close_all_at_exit() -> None:
    for n in list(_OPEN):
        try:
            n.close()
        except Exception:  # noqa: BLE001
            pass


class ZenohLinkError(RuntimeError):
    """The session could not be opened or a key declared: one line."""


class Publisher:
    """Puts one topic's samples, each with its rmw_zenoh attachment."""

    def __init__(self, pub, gid: bytes, after_put=None):
        self._pub = pub
        self.gid = gid
        self.seq = 0
        self.sent = 0
        self.dropped = 0
        self._after_put = after_put

    def put(self, payload: bytes) -> bool:
        self.seq += 1
        att = ATTACHMENT.pack(self.seq, time.time_ns(), GID_SIZE, self.gid)     # Attachment(...).pack(), 4 us less
        try:
            self._pub.put(payload, attachment=att)
        except Exception:  # noqa: BLE001 - a closed or congested session never raises into the caller
            self.dropped += 1
            return False
        self.sent += 1
        if self._after_put is not None:
            self._after_put()
        return True


class ZenohNode:
    """A zenoh session with PX4-bridge publishers, subscribers and tokens."""

    def __init__(self, *, mode: str = "peer", listen=(), connect=(), domain: int = 0,
                 name: str = "px4_zenoh", reg: Registry | None = None, multicast_scouting: bool = False,
                 share: "ZenohNode | None" = None, poll: bool = False, release: str | None = None):
        """``poll``: this session will be shared, deliver by polling (see the
        module doc); ``share``: use that (polling) node's session, which stays
        its owner's to close."""
        self.reg = reg or (registry(release) if release else registry())
        self.domain = int(domain)
        self.name = name
        self._owns_session = share is None
        if share is not None:
            self.session = share.session
        else:
            try:
                self.session = zenoh.open(make_config(mode, list(listen), list(connect), multicast_scouting, 2000))
            except Exception as e:  # noqa: BLE001 - zenoh errors carry no stable type
                raise ZenohLinkError(f"cannot open a zenoh session ({name}, {mode}, listen {list(listen)}, "
                                     f"connect {list(connect)}): {_short(e)}") from None
        _OPEN.add(self)
        self.zid = str(self.session.info.zid())
        self.guid = os.urandom(16).hex()
        self.shared = share is not None
        if share is not None and not share.poll:
            raise ValueError("share: the session's owner must be a polling node (poll=True)")
        self.poll = poll or share is not None
        self._group = share._group if share is not None else []
        self._group.append(self)
        self._chans: list = []
        self._chan_dirs: dict = {}
        self._timer = None
        self._expected = 0            # local puts on topics we read, not yet seen in our channels
        self._spins = 0
        self.rx_seen = 0
        self.late_polls = 0
        self._declared: list = []
        self._pubs: dict[str, Publisher] = {}
        self._loop = None
        self._q: collections.deque = collections.deque(maxlen=4096)
        self._pending = False
        self._closed = False
        self.rx_samples = 0
        self.rx_before_attach = 0
        self.handler_errors = 0

    # -- declarations ----------------------------------------------------------
    def _declare(self, what: str, fn):
        try:
            obj = fn()
        except Exception as e:  # noqa: BLE001
            raise ZenohLinkError(f"{self.name}: cannot declare {what}: {_short(e)}") from None
        self._declared.append(obj)
        return obj

    def publisher(self, topic: str) -> Publisher:
        key = self.reg.key(topic, self.domain)
        p = self._declare(key, lambda: self.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP, express=True))
        d = TOPICS[topic].direction
        pub = Publisher(p, os.urandom(16), (lambda d=d: self._kick_group(d)) if self.poll else None)
        self._pubs[topic] = pub
        return pub

    def subscribe(self, topic: str, handler: Callable[[str, bytes, bytes | None, int], None]) -> None:
        """``handler(key, payload, attachment, rx_ns)`` on the loop, for any type hash."""
        t = TOPICS[topic]
        key = f"{self.domain}/{t.path}/*/*"
        if self.poll:
            # one channel per direction keeps the order of samples across topics
            # (an ACK, then the first state after it)
            if t.direction not in self._chan_dirs:
                wide = f"{self.domain}/fmu/{t.direction}/**"
                sub = self._declare(wide, lambda: self.session.declare_subscriber(
                    wide, zenoh.handlers.FifoChannel(4096)))
                self._chan_dirs[t.direction] = {}
                self._chans.append((sub.handler, self._chan_dirs[t.direction]))
            self._chan_dirs[t.direction][topic] = handler
            return

        def on_sample(s, handler=handler):
            att = s.attachment
            self._enqueue((handler, str(s.key_expr), s.payload.to_bytes(),
                           None if att is None else att.to_bytes(), time.perf_counter_ns()))
        self._declare(key, lambda: self.session.declare_subscriber(key, on_sample))

    def declare_tokens(self, publishes=(), subscribes=()) -> list[str]:
        """The rmw_zenoh node token and one MP/MS token per topic; their keys."""
        keys = [node_token(self.domain, self.zid, self.guid)]
        keys += [entity_token(self.reg, self.domain, self.zid, self.guid, t, True) for t in publishes]
        keys += [entity_token(self.reg, self.domain, self.zid, self.guid, t, False) for t in subscribes]
        for k in keys:
            self._declare(k, lambda k=k: self.session.liveliness().declare_token(k))
        return keys

    def graph(self, timeout_s: float = 1.0) -> list[str]:
        """Keys of every liveliness token visible now (``@ros2_lv/<domain>/**``)."""
        out = []
        try:
            for r in self.session.liveliness().get(f"@ros2_lv/{self.domain}/**", timeout=timeout_s):
                if r.ok is not None:
                    out.append(str(r.ok.key_expr))
        except Exception as e:  # noqa: BLE001
            log.warning("%s: liveliness query failed (%s)", self.name, _short(e))
        return out

    # -- delivery on the loop -----------------------------------------------------
    def attach(self, loop) -> None:
        self._loop = loop
        if self.poll and self._timer is None:
            self._timer = loop.call_later(0.02, self._tick)

    # polling nodes
    def _kick_group(self, direction: str) -> None:
        """After a put on a ``direction`` topic: wake the nodes of the group that read it."""
        for n in self._group:
            if direction in n._chan_dirs:
                n._expected += 1
                n._kick()

    def _kick(self) -> None:
        if self._chans and not self._pending and self._loop is not None and not self._closed:
            self._pending = True
            self._loop.call_soon(self._poll)

    def _tick(self) -> None:
        if self._closed or self._loop is None:
            return
        self._poll()
        self._timer = self._loop.call_later(0.02, self._tick)

    def _poll(self) -> None:
        self._pending = False
        n0 = self.rx_seen
        self._drain_channels()
        got = self.rx_seen - n0
        self._expected = max(0, self._expected - got)
        if got:
            self._spins = 0
        if self._spins > 1200:        # ~1 s: that sample was dropped, stop looking for it
            self._expected = self._spins = 0
        if self._expected and not self._closed and self._loop is not None:
            # zenoh has not routed a local put into the channel yet (rare): look
            # again on the next loop turn, then every millisecond
            self._spins += 1
            self.late_polls += 1
            if not self._pending:
                self._pending = True
                if self._spins < 200:
                    self._loop.call_soon(self._poll)
                else:
                    self._loop.call_later(0.001, self._poll)

    def _drain_channels(self) -> None:
        for ch, handlers in self._chans:
            while True:
                try:
                    s = ch.try_recv()
                except Exception:  # noqa: BLE001 - undeclared while polling
                    return
                if s is None:
                    break
                self.rx_seen += 1
                key = str(s.key_expr)
                parts = key.split("/", 5)
                handler = handlers.get(parts[3]) if len(parts) == 6 else None
                if handler is None:
                    continue            # a topic this side does not read
                att = s.attachment
                self.rx_samples += 1
                try:
                    handler(key, s.payload.to_bytes(), None if att is None else att.to_bytes(),
                            time.perf_counter_ns())
                except Exception:  # noqa: BLE001 - a bug in a handler is logged, the link survives
                    self.handler_errors += 1
                    log.exception("%s: handler error", self.name)

    def _enqueue(self, item) -> None:
        """zenoh's thread: queue and wake the loop (once per burst)."""
        if self._closed:
            return
        loop = self._loop
        if loop is None:
            self.rx_before_attach += 1
            return
        self._q.append(item)
        if not self._pending:
            self._pending = True
            try:
                loop.call_soon_threadsafe(self._drain)
            except RuntimeError:      # loop closed
                pass

    def _drain(self) -> None:
        self._pending = False
        q = self._q
        while q:
            handler, key, payload, att, rx_ns = q.popleft()
            self.rx_samples += 1
            try:
                handler(key, payload, att, rx_ns)
            except Exception:  # noqa: BLE001 - a bug in a handler is logged, the link survives
                self.handler_errors += 1
                log.exception("%s: handler error on %s", self.name, key)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._timer is not None:
            self._timer.cancel()
        self._chans = []
        _release(self.session if self._owns_session else None, self._declared)
        self._declared = []
        _OPEN.discard(self)
