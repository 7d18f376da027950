"""The sinks every flight feeds, on hardware and in simulation: the flight
log and zenoh telemetry.  A sink failing to start is a warning, never a
reason not to fly."""
from __future__ import annotations

import sys

from .config import Config
from .mission import Scenario


def make_sinks(cfg: Config, sc: Scenario, transport: str, realtime: bool, quiet: bool = False, truth=None):
    """Flight log, telemetry and (on a terminal, unless ``quiet``) the
    progress line; each one failing to start is a warning, never a reason
    not to fly.  ``truth``: the dtype of the truth rows the harness records
    beside the flight (None on hardware), for the log."""
    sinks, info = [], {}
    from .progress import ProgressLine
    line = ProgressLine.for_terminal(sc, quiet)
    if line is not None:
        sinks.append(line)
    if cfg.log.enabled:
        try:
            from offboard.flightlog.recorder import ULogSink
            sink = ULogSink.for_flight(cfg, sc, transport=transport, lockstep=not realtime, truth=truth)
            sinks.append(sink)
            info["log_path"] = str(sink.path)
        except ImportError:
            pass
        except Exception as e:  # noqa: BLE001 - logging must never stop a flight
            print(f"hexa: warning: flight log disabled ({e})", file=sys.stderr)
    if cfg.telemetry.enabled:
        try:
            from offboard.telemetry.sink import TelemetrySink
            sinks.append(TelemetrySink(cfg, sc))
        except ImportError:
            pass
        except Exception as e:  # noqa: BLE001
            print(f"hexa: warning: telemetry disabled ({e})", file=sys.stderr)
    return sinks, info


def close_sinks(sinks, summary=None) -> None:
    """Close every sink; the flight log also stores the flight's summary."""
    from offboard.flightlog.recorder import ULogSink
    for s in sinks:
        try:
            s.close(summary) if isinstance(s, ULogSink) else s.close()
        except Exception as e:  # noqa: BLE001
            print(f"hexa: warning: {type(s).__name__} did not close cleanly ({e})", file=sys.stderr)
