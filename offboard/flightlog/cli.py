"""``hexa log list|report|replay|export``: entry points taking an argparse
Namespace and returning the exit code (0 ok, 1 replay mismatch, 2 bad input).

Wire them with :func:`add_log_commands` (declares the arguments and sets
``func``), or call the ``*_main`` functions with a Namespace holding the
attributes documented on each.  User mistakes give one line on stderr,
never a traceback (``HEXA_DEBUG=1`` re-raises internal errors).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from flight_logs.reader import LogError

EXIT_OK, EXIT_MISMATCH, EXIT_USAGE = 0, 1, 2


def _err(cmd: str, msg: str) -> None:
    print(f"hexa log {cmd}: error: {msg}", file=sys.stderr)


def _warn(cmd: str, msg: str) -> None:
    print(f"hexa log {cmd}: warning: {msg}", file=sys.stderr)


def _guard(cmd: str, fn, args) -> int:
    try:
        return fn(args)
    except LogError as e:
        _err(cmd, str(e))
        return EXIT_USAGE
    except OSError as e:   # writing --json / --figures / --csv
        _err(cmd, f"{e.filename or ''}: {e.strerror or e}".lstrip(": "))
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    except Exception as e:
        if os.environ.get("HEXA_DEBUG"):
            raise
        _err(cmd, f"internal error ({type(e).__name__}: {e}); set HEXA_DEBUG=1 for details")
        return 3


def _write_json(path: str, obj) -> None:
    """JSON with NaN/inf as null (strict JSON readers choke on NaN)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_nan_to_none(obj), indent=2, default=str) + "\n")


def _nan_to_none(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    return obj


def _read(cmd: str, path):
    from .reader import read_flight
    flight = read_flight(path)
    for w in flight.warnings:
        _warn(cmd, f"{flight.path}: {w}")
    return flight


# ---------------------------------------------------------------------------

def _list(args) -> int:
    from .report import list_flights
    d = Path(getattr(args, "dir", None) or "logs")
    if not d.is_dir():
        raise LogError(f"{d}: no such directory")
    rows = list_flights(d)
    if getattr(args, "json", None):
        _write_json(args.json, rows)
    if not rows:
        print(f"no flight logs (*.ulg) in {d}")
        return EXIT_OK
    w = max(24, *(len(r["file"]) for r in rows))
    print(f"{'file':<{w}}  {'scenario':<18}{'duration':>10}  {'verdict':<14}{'result':<9}{'max gen J':>11}{'tank min':>10}")
    for r in rows:
        if "error" in r:
            print(f"{r['file']:<{w}}  unreadable: {r['error']}")
            continue
        tank = "-" if r["tank_min_J"] is None else f"{r['tank_min_J']:.2f} J"
        cut = "" if r["closed"] else "  (cut: not closed)"
        gen = "-" if r.get("max_generation_J") is None else f"{r['max_generation_J']:+.4f}"
        why = f"  ({r['verdict_reason']})" if r["verdict"] != "completed" and r["verdict_reason"] else ""
        print(f"{r['file']:<{w}}  {r['scenario']:<18}{r['duration_s']:>8.2f} s  {r['verdict']:<14}{r['result']:<9}"
              f"{gen:>11}{tank:>10}{cut}{why}")
    return EXIT_OK


def log_list_main(args: argparse.Namespace) -> int:
    """``hexa log list [DIR] [--json PATH]``: flights in DIR (default ./logs)
    with duration, scenario, verdict, result (passive/active/n/a, completed
    flights only) and tank minimum.
    Namespace: ``dir`` (str|None), ``json`` (str|None)."""
    return _guard("list", _list, args)


def _report(args) -> int:
    from .reader import summary_from_log
    from .report import report_text, write_figures
    flight = _read("report", args.file)
    summary = summary_from_log(flight)
    print(report_text(flight, summary))
    if getattr(args, "json", None):
        _write_json(args.json, summary)
        print(f"json       {args.json}")
    if getattr(args, "figures", None):
        for p in write_figures(flight, args.figures):
            print(f"figure     {p}")
    return EXIT_OK


def log_report_main(args: argparse.Namespace) -> int:
    """``hexa log report FILE [--json PATH] [--figures DIR]``: the flight's
    summary recomputed from the log (same table and JSON as ``hexa sim``)
    and the paper's figures as PNGs.  Namespace: ``file``, ``json``, ``figures``."""
    return _guard("report", _report, args)


def _replay(args) -> int:
    from .replay import replay
    flight = _read("replay", args.file)
    tol = float(getattr(args, "tolerance", 0.0) or 0.0)
    if not tol >= 0:
        raise LogError(f"--tolerance {tol}: must be >= 0")
    res = replay(flight)
    lock = "lockstep" if flight.info.get("lockstep") else "real-time"
    print(f"replay     {flight.path}")
    print(f"           {res.n} control periods ({lock}, {flight.info.get('transport')}), controller "
          f"rebuilt from the logged config at {flight.rate_hz:g} Hz, fed the logged state and reference")
    print("")
    print(f"{'output':<34}{'max |diff|':>12}{'periods':>10}  first at")
    for d in res.fields:
        first = "-" if d.first_t_s is None else f"{d.first_t_s:.3f} s"
        print(f"{d.name:<34}{d.max_abs:>12.3g}{d.n_diff:>10}  {first}")
    bad = res.mismatches(tol)
    print("")
    c = res.commands
    if c.n_diff == 0:
        print("commands   rotor commands match the log bit for bit")
    else:
        print(f"commands   rotor commands DIFFER in {c.n_diff} of {res.n} periods, max |diff| {c.max_abs:.3g} "
              f"(first at t = {c.first_t_s:.3f} s)")
    if getattr(args, "json", None):
        _write_json(args.json, {"log_path": flight.path, "periods": res.n, "tolerance": tol,
                                "commands_bit_exact": res.commands_match,
                                "match": not bad,
                                "fields": [vars(d) for d in res.fields]})
    if bad:
        print(f"result     MISMATCH: {len(bad)} output field(s) differ beyond tolerance {tol:g}")
        return EXIT_MISMATCH
    print("result     match" + ("" if tol == 0 else f" (tolerance {tol:g})"))
    return EXIT_OK


def log_replay_main(args: argparse.Namespace) -> int:
    """``hexa log replay FILE [--tolerance X] [--json PATH]``: re-run the
    controller on the logged inputs; exit 1 if any output differs by more
    than X (default 0: bit for bit).  Namespace: ``file``, ``tolerance``, ``json``."""
    return _guard("replay", _replay, args)


def _export(args) -> int:
    from flight_logs.export import export_csv
    out = getattr(args, "csv", None)
    if not out:
        raise LogError("nothing to do: give --csv DIR")
    files = export_csv(args.file, out)
    print(f"wrote {len(files)} files to {out}")
    for p in files:
        print(f"  {p.name}")
    return EXIT_OK


def log_export_main(args: argparse.Namespace) -> int:
    """``hexa log export FILE --csv DIR``: one CSV per topic (any ULog), plus
    messages, parameters and the config/scenario TOML.  Namespace: ``file``, ``csv``."""
    return _guard("export", _export, args)


def add_log_commands(subparsers) -> None:
    """Declare ``list``, ``report``, ``replay``, ``export`` on the
    subparsers of ``hexa log``; each sets ``func`` to its ``*_main``."""
    p = subparsers.add_parser("list", help="flights in a log directory")
    p.add_argument("dir", nargs="?", default="logs", help="log directory (default: logs)")
    p.add_argument("--json", metavar="PATH", help="also write the list as JSON")
    p.set_defaults(func=log_list_main)
    p = subparsers.add_parser("report", help="summary and figures of a flight log")
    p.add_argument("file", help="a .ulg flight log")
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON (same keys as hexa sim)")
    p.add_argument("--figures", metavar="DIR", help="write PNG figures into DIR")
    p.set_defaults(func=log_report_main)
    p = subparsers.add_parser("replay", help="re-run the controller on a log and compare its commands")
    p.add_argument("file", help="a .ulg flight log")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="X",
                   help="largest accepted |difference| (default 0: bit for bit)")
    p.add_argument("--json", metavar="PATH", help="write the comparison as JSON")
    p.set_defaults(func=log_replay_main)
    p = subparsers.add_parser("export", help="convert a log to CSV files")
    p.add_argument("file", help="a .ulg file")
    p.add_argument("--csv", metavar="DIR", required=True, help="output directory")
    p.set_defaults(func=log_export_main)


def add_log_parser(p: argparse.ArgumentParser) -> None:
    """`hexa log ACTION ...` on parser ``p``."""
    add_log_commands(p.add_subparsers(dest="log_cmd", metavar="ACTION", required=True))
