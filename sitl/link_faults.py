"""A transport wrapper that breaks a link on purpose (tests, the reliability bench)."""
from __future__ import annotations

from offboard.mavlink.transports import Transport


class FaultyTransport(Transport):
    """Wraps a transport.  ``rx_hook(datagrams) -> datagrams`` rewrites what
    is read, ``tx_hook(data) -> list of bytes`` what is written; ``cut_tx`` /
    ``cut_rx`` drop everything in that direction."""

    def __init__(self, inner: Transport, rx_hook=None, tx_hook=None):
        self.inner = inner
        self.name = f"faulty {inner.name}"
        self.rx_hook, self.tx_hook = rx_hook, tx_hook
        self.cut_tx = self.cut_rx = False
        self.dropped_tx = self.dropped_rx = 0
        self.datagrams = inner.datagrams

    def fileno(self):
        return self.inner.fileno()

    def read(self, limit=None):
        data = self.inner.read(limit)
        if self.cut_rx:
            self.dropped_rx += len(data)
            return []
        return self.rx_hook(data) if self.rx_hook else data

    def write(self, data):
        if self.cut_tx:
            self.dropped_tx += 1
            return True          # the sender cannot tell: the packet is lost on the way
        out = self.tx_hook(data) if self.tx_hook else [data]
        ok = True
        for d in out:
            ok = self.inner.write(d) and ok
        return ok

    def attach(self, loop):
        self.inner.attach(loop)

    def verified(self, data):
        self.inner.verified(data)

    def watch_foreign(self, fn):
        self.inner.watch_foreign(fn)

    def close(self):
        self.inner.close()

    def __getattr__(self, name):   # local, remote, _loop ... of the wrapped transport
        return getattr(self.inner, name)


def msgid(packet: bytes) -> int:
    """MAVLink 2 message id of one packet (-1 if it is none)."""
    if len(packet) >= 10 and packet[0] == 0xFD:
        return packet[7] | (packet[8] << 8) | (packet[9] << 16)
    return -1

