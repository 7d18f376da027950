"""``hexa dashboard``: live telemetry in a browser.

A stdlib ``ThreadingHTTPServer`` subscribes to zenoh telemetry and pushes it to
the page with Server-Sent Events. Read-only: the page cannot command anything.

Routes:
  /                       the page (static/index.html, app.js, style.css)
  /plotly.min.js          plotly.js from the installed ``plotly`` Python package
  /events?vehicle=ID      SSE stream: ``vehicles`` events (live ids) and
                          ``batch`` events (JSON arrays of samples)
  /api/vehicles           {"vehicles": [live ids], "seen": [ids with data], ...}
  /api/latest?vehicle=ID  the latest sample of each topic of that vehicle
"""

from __future__ import annotations

import argparse
import collections
import importlib.resources
import json
import logging
import signal
import sys
import threading
import time
from http import HTTPStatus

from ..argtypes import port, zenoh_endpoint
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Optional, Sequence
from urllib.parse import parse_qs, urlsplit

from offboard.telemetry.messages import to_dict
from offboard.telemetry.zenoh_link import (
    DEFAULT_ENDPOINT, Received, TelemetryError, TelemetrySubscriber, close_ignoring_sigint,
)

log = logging.getLogger("offboard.dashboard")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
_MIN_WRITE_GAP_S = 0.015     # coalesce SSE writes: at most ~66 writes/s per client
_KEEPALIVE_S = 10.0

_STATIC_TYPES = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
}


def _static(name: str) -> bytes:
    return (importlib.resources.files("offboard.dashboard") / "static" / name).read_bytes()


def plotly_js_path():
    """plotly.min.js as shipped inside the installed plotly Python package."""
    return importlib.resources.files("plotly") / "package_data" / "plotly.min.js"


# --------------------------------------------------------------------------
# Fan-out from zenoh to the SSE clients
# --------------------------------------------------------------------------

class _Client:
    def __init__(self, vehicle: Optional[str]):
        self.vehicle = vehicle
        self.q: collections.deque = collections.deque(maxlen=5000)
        self.cond = threading.Condition()
        self.vehicles_changed = True

    def push(self, item: str) -> None:
        with self.cond:
            self.q.append(item)
            self.cond.notify()

    def mark_vehicles(self) -> None:
        with self.cond:
            self.vehicles_changed = True
            self.cond.notify()

    def wait(self, timeout: float, closing: threading.Event) -> tuple[list[str], bool]:
        with self.cond:
            if not self.q and not self.vehicles_changed and not closing.is_set():
                self.cond.wait(timeout)
            items = list(self.q)
            self.q.clear()
            changed, self.vehicles_changed = self.vehicles_changed, False
        return items, changed


class DashboardHub:
    """Subscribes to telemetry and keeps what the HTTP side needs."""

    def __init__(self, connect: Sequence[str] = (DEFAULT_ENDPOINT,), mode: str = "peer",
                 key: str = "hexa/**"):
        self.closing = threading.Event()
        self._lock = threading.Lock()
        self._clients: list[_Client] = []
        self.latest: dict[str, dict[str, str]] = {}     # vehicle -> topic -> json
        self.last_rx: dict[str, float] = {}
        self.samples = 0
        self.sub = TelemetrySubscriber(key=key, connect=list(connect), mode=mode,
                                       callback=self._on_sample, on_vehicle=self._on_vehicle)

    def _on_sample(self, r: Received) -> None:
        item = json.dumps({"v": r.vehicle_id, "k": r.topic, "rx": round(r.rx_time * 1000.0, 1),
                           "d": to_dict(r.msg)}, separators=(",", ":"), allow_nan=False)
        with self._lock:
            self.samples += 1
            self.latest.setdefault(r.vehicle_id, {})[r.topic] = item
            self.last_rx[r.vehicle_id] = r.rx_time
            clients = list(self._clients)
        for c in clients:
            if c.vehicle is None or c.vehicle == r.vehicle_id:
                c.push(item)

    def _on_vehicle(self, vehicle_id: str, alive: bool) -> None:
        log.info("vehicle %s %s", vehicle_id, "live" if alive else "gone")
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.mark_vehicles()

    def add_client(self, vehicle: Optional[str]) -> _Client:
        c = _Client(vehicle)
        with self._lock:
            self._clients.append(c)
            for vid, topics in self.latest.items():      # fill the page at once
                if vehicle is None or vid == vehicle:
                    for item in topics.values():
                        c.q.append(item)
        return c

    def remove_client(self, c: _Client) -> None:
        with self._lock:
            if c in self._clients:
                self._clients.remove(c)

    def vehicles_doc(self) -> dict:
        now = time.time()
        with self._lock:
            seen = {v: round(now - t, 3) for v, t in self.last_rx.items()}
            n = self.samples
        return {"vehicles": self.sub.vehicles(), "seen": sorted(seen),
                "last_rx_age_s": seen, "samples": n, "clients": len(self._clients),
                "bad_packets": self.sub.bad_packets, "dropped": self.sub.dropped}

    def latest_doc(self, vehicle: Optional[str]) -> dict:
        with self._lock:
            if vehicle is None:
                src = {v: dict(t) for v, t in self.latest.items()}
            else:
                src = {vehicle: dict(self.latest.get(vehicle, {}))}
        return {v: {k: json.loads(s) for k, s in t.items()} for v, t in src.items()}

    def close(self) -> None:
        self.closing.set()
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.mark_vehicles()
        self.sub.close()


# --------------------------------------------------------------------------
# HTTP
# --------------------------------------------------------------------------

class _Handler(BaseHTTPRequestHandler):
    timeout = 15.0                # s: a connection that sends no request (or takes no data) is dropped
    server_version = "hexa-dashboard/1"
    server: "_HTTPServer"

    def log_message(self, fmt, *args):       # quiet: debug log only
        log.debug("%s " + fmt, self.address_string(), *args)

    def do_HEAD(self):
        self.do_GET(head=True)

    def do_GET(self, head: bool = False):
        url = urlsplit(self.path)
        qs = parse_qs(url.query)
        vehicle = (qs.get("vehicle") or [None])[0] or None
        path = url.path
        try:
            if path in ("/", "/index.html"):
                self._send(_static("index.html"), _STATIC_TYPES["index.html"], head)
            elif path.lstrip("/") in _STATIC_TYPES:
                name = path.lstrip("/")
                self._send(_static(name), _STATIC_TYPES[name], head)
            elif path == "/plotly.min.js":
                self._send(self.server.plotly_js(), "text/javascript; charset=utf-8", head,
                           cache=True)
            elif path == "/api/vehicles":
                self._json(self.server.hub.vehicles_doc(), head)
            elif path == "/api/latest":
                self._json(self.server.hub.latest_doc(vehicle), head)
            elif path == "/events":
                self._events(vehicle)
            else:
                self.send_error(HTTPStatus.NOT_FOUND, "not found")
        except (BrokenPipeError, ConnectionResetError):
            pass

    def _send(self, body: bytes, ctype: str, head: bool, cache: bool = False) -> None:
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=86400" if cache else "no-cache")
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _json(self, doc, head: bool) -> None:
        self._send(json.dumps(doc, allow_nan=False).encode(), "application/json", head)

    def _events(self, vehicle: Optional[str]) -> None:
        hub = self.server.hub
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-cache")
        self.send_header("X-Accel-Buffering", "no")
        self.end_headers()
        client = hub.add_client(vehicle)
        w = self.wfile
        try:
            w.write(b"retry: 1000\n\n")
            last_write = time.monotonic()
            while not hub.closing.is_set():
                items, changed = client.wait(_KEEPALIVE_S, hub.closing)
                out = []
                if changed:
                    doc = {"vehicles": hub.sub.vehicles(), "bad_packets": hub.sub.bad_packets}
                    out.append(b"event: vehicles\ndata: " + json.dumps(doc).encode() + b"\n\n")
                if items:
                    out.append(b"event: batch\ndata: [" + ",".join(items).encode() + b"]\n\n")
                if not out:
                    out.append(b": keepalive\n\n")
                w.write(b"".join(out))
                w.flush()
                gap = _MIN_WRITE_GAP_S - (time.monotonic() - last_write)
                if gap > 0:
                    time.sleep(gap)
                last_write = time.monotonic()
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass
        finally:
            hub.remove_client(client)
        self.close_connection = True


class _HTTPServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 128      # many browsers at once wait in the kernel's queue, not in SYN retries

    def __init__(self, addr, hub: DashboardHub):
        self.hub = hub
        self._plotly: Optional[bytes] = None
        super().__init__(addr, _Handler)

    def plotly_js(self) -> bytes:
        if self._plotly is None:
            self._plotly = plotly_js_path().read_bytes()
        return self._plotly


class DashboardServer:
    """The dashboard: zenoh subscription + HTTP server. ``start()`` serves on a
    background thread (tests), ``serve_forever()`` on the caller's."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 connect: Sequence[str] = (DEFAULT_ENDPOINT,), mode: str = "peer"):
        self.hub = DashboardHub(connect=connect, mode=mode)
        try:
            self.httpd = _HTTPServer((host, int(port)), self.hub)
        except BaseException:
            self.hub.close()
            raise
        self._thread: Optional[threading.Thread] = None
        self._closed = False

    @property
    def port(self) -> int:
        return self.httpd.server_address[1]

    @property
    def url(self) -> str:
        host = self.httpd.server_address[0]
        return f"http://{host}:{self.port}/"

    def start(self) -> "DashboardServer":
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="dashboard-http", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self.httpd.serve_forever(poll_interval=0.2)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.hub.closing.set()
        if self._thread is not None:
            self.httpd.shutdown()
            self._thread.join(timeout=2.0)
        self.httpd.server_close()
        self.hub.close()

    def __enter__(self) -> "DashboardServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def serve(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
          connect: Sequence[str] = (DEFAULT_ENDPOINT,), mode: str = "peer",
          quiet: bool = False) -> int:
    """Run the dashboard until Ctrl-C (or SIGTERM). Returns an exit code."""
    srv = None
    old_term = None
    try:
        old_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    except (ValueError, OSError):        # not the main thread
        pass
    try:
        try:
            srv = DashboardServer(host, port, connect, mode)
        except OSError as e:
            print(f"hexa dashboard: cannot listen on {host}:{port}: {e.strerror or e}",
                  file=sys.stderr)
            return 2
        except (TelemetryError, ValueError) as e:
            print(f"hexa dashboard: {e}", file=sys.stderr)
            return 2
        if not quiet:
            print(f"hexa dashboard: {srv.url}  (telemetry from {', '.join(connect)};"
                  " Ctrl-C to stop)", flush=True)
            if host not in ("127.0.0.1", "localhost", "::1"):
                print("hexa dashboard: warning: read-only but unauthenticated; "
                      f"anyone who reaches {host} can watch", file=sys.stderr)
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        if srv is not None:
            close_ignoring_sigint(srv)
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--host", default=DEFAULT_HOST, help=f"HTTP address (default {DEFAULT_HOST})")
    p.add_argument("--port", type=port, default=DEFAULT_PORT,
                   help=f"HTTP port (default {DEFAULT_PORT}; 0 = any free port)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", type=zenoh_endpoint,
                   help=f"zenoh endpoint (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--mode", choices=("peer", "client"), default="peer",
                   help="zenoh mode (default peer)")
    return p


def main(args: Optional[argparse.Namespace | Sequence[str]] = None) -> int:
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_arguments(argparse.ArgumentParser(
            prog="hexa dashboard", description="Live telemetry in a browser (read-only)."))
        args = parser.parse_args(None if args is None else list(args))
    if not 0 <= args.port <= 65535:
        print(f"hexa dashboard: invalid port {args.port}", file=sys.stderr)
        return 2
    return serve(args.host, args.port, args.connect or [DEFAULT_ENDPOINT], args.mode)


if __name__ == "__main__":      # python -m offboard.dashboard.server
    sys.exit(main())
