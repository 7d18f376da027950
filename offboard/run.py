"""Orchestration of `hexa sim`: plant + flight computer over the chosen
transport, with the flight log and telemetry attached as sinks."""
from __future__ import annotations

import sys

from .config import Config
from .mission import Scenario


def make_sinks(cfg: Config, sc: Scenario, transport: str, realtime: bool):
    """Flight log and telemetry sinks; each one failing to start is a warning,
    never a reason not to fly."""
    sinks, info = [], {}
    if cfg.log.enabled:
        try:
            from flight_logs.recorder import ULogSink
            sink = ULogSink.for_flight(cfg, sc, transport=transport, lockstep=not realtime)
            sinks.append(sink)
            info["log_path"] = str(sink.path)
        except ImportError:
            pass
        except Exception as e:  # noqa: BLE001 - logging must never stop a flight
            print(f"hexa: warning: flight log disabled ({e})", file=sys.stderr)
    if cfg.telemetry.enabled:
        try:
            from .telemetry.sink import TelemetrySink
            sinks.append(TelemetrySink(cfg, sc))
        except ImportError:
            pass
        except Exception as e:  # noqa: BLE001
            print(f"hexa: warning: telemetry disabled ({e})", file=sys.stderr)
    return sinks, info


def close_sinks(sinks, summary=None) -> None:
    """Close every sink; the flight log also stores the flight's summary."""
    from flight_logs.recorder import ULogSink
    for s in sinks:
        try:
            s.close(summary) if isinstance(s, ULogSink) else s.close()
        except Exception as e:  # noqa: BLE001
            print(f"hexa: warning: {type(s).__name__} did not close cleanly ({e})", file=sys.stderr)


class FlightFailed(RuntimeError):
    """The simulated flight did not complete (the message says why)."""


def fly_simulation(cfg: Config, sc: Scenario, *, transport: str = "udp", realtime: bool = False,
                   quiet: bool = False, signing_key: bytes | None = None) -> dict:
    sinks, info = make_sinks(cfg, sc, transport, realtime)
    summary = None
    try:
        if transport == "inproc":
            from .sim import run_inproc
            result = run_inproc(cfg, sc, sinks=sinks, realtime=realtime)
        else:
            from .sim_link import SimLinkError, run_sim
            try:
                result = run_sim(cfg, sc, transport=transport, realtime=realtime, sinks=sinks,
                                 signing_key=signing_key)
            except SimLinkError as e:
                raise FlightFailed(str(e)) from None
        summary = dict(result.summary)
        summary.update(info)
    finally:
        close_sinks(sinks, summary)
    return summary
