"""Telemetry benchmarks.

``run()`` returns:
  publish_us_median / publish_us_p99   publish() cost on the caller's thread
                                       (full path: encode + enqueue), target <= 5 us
  publish_decimated_us_median          publish() of a sample dropped by rate decimation
  dashboard_e2e_ms_median              sample published -> drawn in the dashboard page
                                       (headless Chromium; target <= 100 ms). NaN when
                                       chromium is not installed.

Also home of ``Chromium``, a minimal headless-Chromium driver speaking the
DevTools protocol over ``--remote-debugging-pipe`` (stdlib only), used by the
dashboard tests and the end-to-end latency measure.

    python -m offboard.telemetry.bench
"""

from __future__ import annotations

import base64
import fcntl
import json
import math
import os
import queue
import shutil
import socket
import subprocess
import tempfile
import threading
import time
from typing import Any, Optional

from .messages import Energy, Force, Rotors, State, Status
from .zenoh_link import TelemetryPublisher, TelemetrySubscriber

CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--mute-audio", "--hide-scrollbars",
]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def find_chromium() -> Optional[str]:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class CDPError(RuntimeError):
    pass


class Chromium:
    """Headless Chromium driven over the DevTools pipe (fds 3/4, NUL-framed JSON)."""

    def __init__(self, exe: Optional[str] = None, window: tuple[int, int] = (1400, 1000),
                 user_data_dir: Optional[str] = None):
        exe = exe or find_chromium()
        if exe is None:
            raise FileNotFoundError("chromium is not installed")
        self._tmp = None
        if user_data_dir is None:
            self._tmp = tempfile.mkdtemp(prefix="hexa-chromium-")
            user_data_dir = self._tmp
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def _fds():                      # child: our pipes become fds 3 and 4
            a = fcntl.fcntl(to_chrome_r, fcntl.F_DUPFD, 10)     # >= 10: never 3 or 4
            b = fcntl.fcntl(from_chrome_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, f"--user-data-dir={user_data_dir}",
             f"--window-size={window[0]},{window[1]}", "--remote-debugging-pipe", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=_fds, close_fds=False)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._next_id = 0
        self._waiting: dict[int, queue.Queue] = {}
        self._lock = threading.Lock()
        self.console: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True, name="cdp-reader")
        self._reader.start()
        self.session: Optional[str] = None
        self.window = window

    # -- protocol -------------------------------------------------------------
    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._from_chrome, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                break
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                try:
                    msg = json.loads(raw)
                except ValueError:
                    continue
                if "id" in msg:
                    q = self._waiting.pop(msg["id"], None)
                    if q is not None:
                        q.put(msg)
                elif msg.get("method") == "Runtime.exceptionThrown":
                    d = msg["params"]["exceptionDetails"]
                    self.console.append("exception: " + str(d.get("exception", {})
                                                            .get("description", d.get("text"))))
                elif msg.get("method") == "Runtime.consoleAPICalled":
                    args = msg["params"].get("args", [])
                    self.console.append(" ".join(str(a.get("value", a.get("description")))
                                                 for a in args))
        for q in list(self._waiting.values()):
            q.put({"error": {"message": "chromium closed the pipe"}})

    def send(self, method: str, params: Optional[dict] = None, timeout: float = 10.0,
             session: Any = True) -> dict:
        with self._lock:
            self._next_id += 1
            mid = self._next_id
            q: queue.Queue = queue.Queue()
            self._waiting[mid] = q
        msg: dict[str, Any] = {"id": mid, "method": method, "params": params or {}}
        sid = self.session if session is True else session
        if sid:
            msg["sessionId"] = sid
        os.write(self._to_chrome, json.dumps(msg).encode() + b"\0")
        try:
            reply = q.get(timeout=timeout)
        except queue.Empty:
            self._waiting.pop(mid, None)
            raise CDPError(f"{method}: no reply in {timeout} s") from None
        if "error" in reply:
            raise CDPError(f"{method}: {reply['error'].get('message')}")
        return reply.get("result", {})

    # -- convenience ----------------------------------------------------------
    def open(self, url: str, timeout: float = 15.0) -> None:
        """Attach to the page target and load url."""
        targets = self.send("Target.getTargets", session=None, timeout=timeout)["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self.session = self.send("Target.attachToTarget",
                                 {"targetId": page["targetId"], "flatten": True},
                                 session=None, timeout=timeout)["sessionId"]
        self.send("Runtime.enable")
        self.send("Page.enable")
        self.send("Emulation.setDeviceMetricsOverride",
                  {"width": self.window[0], "height": self.window[1],
                   "deviceScaleFactor": 1, "mobile": False})
        self.send("Page.navigate", {"url": url}, timeout=timeout)

    def evaluate(self, expr: str, timeout: float = 10.0) -> Any:
        r = self.send("Runtime.evaluate", {"expression": expr, "returnByValue": True,
                                           "awaitPromise": True}, timeout=timeout)
        if "exceptionDetails" in r:
            raise CDPError(f"evaluate {expr!r}: {r['exceptionDetails'].get('text')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expr: str, timeout: float = 10.0, poll: float = 0.1) -> Any:
        """Poll a JS expression until truthy; returns its value (CDPError on timeout)."""
        end = time.monotonic() + timeout
        last = None
        while time.monotonic() < end:
            try:
                last = self.evaluate(expr)
            except CDPError:
                last = None
            if last:
                return last
            time.sleep(poll)
        raise CDPError(f"timed out waiting for {expr!r} (last value {last!r}); "
                       f"console: {self.console[-5:]}")

    def screenshot(self, path: str) -> None:
        data = self.send("Page.captureScreenshot", {"format": "png"}, timeout=20.0)["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(data))

    def dom(self) -> str:
        return self.evaluate("document.documentElement.outerHTML")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("Browser.close", session=None, timeout=3.0)
            except Exception:
                pass
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        for fd in (self._to_chrome, self._from_chrome):
            try:
                os.close(fd)
            except OSError:
                pass
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> "Chromium":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------
# Benchmarks
# --------------------------------------------------------------------------

def _sample_messages(t: float):
    return [
        State(t, (0.1, 1.0, -1.5), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.01)),
        Force(t, 10.0, 9.9, 10.05, True),
        Energy(t, 99.0, 91.0, 101.0, 0.5, 0.1, 1, 1, -0.05),
        Rotors(t, (6.0,) * 6, (0.4,) * 6, 16.0, 0),
    ]


def bench_publish(n: int = 20000) -> dict[str, float]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    out: dict[str, float] = {}
    with TelemetrySubscriber(connect=[ep], callback=lambda r: None), \
            TelemetryPublisher(vehicle_id="bench", listen=[ep], max_rate_hz=0) as pub:
        msgs = _sample_messages(1.0)
        clock = time.perf_counter_ns
        for _ in range(2000):                      # warm up
            pub.publish(msgs[0])
        dts = []
        for i in range(n):
            m = msgs[i & 3]
            t0 = clock()
            pub.publish(m)
            dts.append(clock() - t0)
            if i % 64 == 0:
                time.sleep(0.0005)                 # let the worker drain, like a control loop
        dts.sort()
        out["publish_us_median"] = dts[len(dts) // 2] / 1000.0
        out["publish_us_p99"] = dts[int(len(dts) * 0.99)] / 1000.0
    with TelemetryPublisher(vehicle_id="bench2", listen=[], max_rate_hz=50.0) as pub:
        m = _sample_messages(1.0)[0]
        pub.publish(m)
        dts = []
        for _ in range(n):
            t0 = clock()
            pub.publish(m)
            dts.append(clock() - t0)
        dts.sort()
        out["publish_decimated_us_median"] = dts[len(dts) // 2] / 1000.0
    return out


def bench_dashboard_e2e(duration_s: float = 4.0) -> dict[str, float]:
    """Median publish -> drawn latency in the page, ms (state.t carries wall time)."""
    from offboard.dashboard.server import DashboardServer
    if find_chromium() is None:
        return {"dashboard_e2e_ms_median": math.nan}
    ep = f"tcp/127.0.0.1:{free_port()}"
    stop = threading.Event()
    with TelemetryPublisher(vehicle_id="bench", listen=[ep]) as pub, \
            DashboardServer(port=0, connect=[ep]) as srv:
        srv.start()

        def feed():
            while not stop.is_set():
                now = time.time()
                for m in _sample_messages(now):
                    pub.publish(m)
                pub.publish(Status(now, "bench", "OFFBOARD", True, "bench", False, 250.0,
                                   1.0, 0, 0, 2.0))
                time.sleep(0.004)          # 250 Hz control loop, decimated to 50 Hz

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        try:
            with Chromium() as ch:
                ch.open(srv.url + "?bench=1&vehicle=bench")
                ch.wait_for("window.hexaDash && hexaDash.draws > 5", timeout=15.0)
                time.sleep(duration_s)
                e2e = ch.evaluate("hexaDash.e2eMs")
                fps = ch.evaluate("hexaDash.draws")
                if os.environ.get("HEXA_BENCH_VERBOSE"):
                    print(ch.evaluate("JSON.stringify(hexaDash.plotMs)"))
        finally:
            stop.set()
            th.join(timeout=2.0)
    return {"dashboard_e2e_ms_median": float(e2e) if e2e is not None else math.nan,
            "dashboard_draws": float(fps)}


def run() -> dict[str, float]:
    out = bench_publish()
    try:
        out.update(bench_dashboard_e2e())
    except Exception as e:          # a benchmark never takes the caller down
        out["dashboard_e2e_ms_median"] = math.nan
        out["dashboard_e2e_error"] = math.nan
        print(f"dashboard e2e benchmark failed: {e}")
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:32s} {v:10.3f}")
