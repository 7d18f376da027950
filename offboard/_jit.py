"""One place that decides how the hot-path math is compiled.

The controller and the physics run thousands of small 3x3/6x6 steps per
simulated second; numpy dispatch (~1 us per call) would dominate, so the
pure-math layers are written once in plain numpy style and compiled with
numba.  ``NUMBA_DISABLE_JIT=1`` runs the very same code as plain Python,
which is what you want in a debugger.

Compiled code is never stale.  numba's disk cache is keyed per source file:
a kernel inlines the kernels it calls from *other* files, and an edit there
does not invalidate it (a changed ``geometry.py`` left the compiled
controller running the old code).  So the cache lives in a folder named
after a hash of every source file of the project's packages that can take
part in compiled code -- those that mention ``njit``, ``numba`` or a
``dtype`` (kernels, and the records and constants they freeze in)
(``~/.cache/hexa/numba/<checkout>/<hash>``, or under ``NUMBA_CACHE_DIR`` when
that is set): an edit to any of them starts a fresh cache, an edit to the app or the
CLI does not.  Where no cache folder can be
written, kernels compile in memory (no disk cache at all).
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import numba
from numba import njit as _njit

# the project's packages whose sources can hold (or be inlined into) kernels
_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("offboard", "sitl", "flight_logs")
_KEEP = 4          # cache folders of other source versions kept (older ones are pruned)


_MARKS = (b"njit", b"numba", b"dtype")


def source_hash() -> str:
    """Hash (path and bytes) of every .py file of the project's packages that
    can take part in compiled code."""
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        base = _ROOT / pkg
        if not base.is_dir():
            continue
        for p in sorted(base.rglob("*.py")):
            data = p.read_bytes()
            if any(m in data for m in _MARKS):
                h.update(str(p.relative_to(_ROOT)).encode())
                h.update(data)
    return h.hexdigest()[:16]


def _cache_dir() -> str | None:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "hexa", "numba")
    # one folder per checkout, so that several checkouts never evict each other
    base = os.path.join(base, hashlib.sha256(str(_ROOT).encode()).hexdigest()[:12])
    d = os.path.join(base, source_hash())
    try:
        os.makedirs(d, exist_ok=True)
        if not os.access(d, os.W_OK):
            return None
    except OSError:
        return None
    _prune(base, keep=d)
    return d


def _prune(base: str, keep: str) -> None:
    """Drop the oldest cache folders of other source versions."""
    try:
        others = [e for e in os.scandir(base) if e.is_dir() and e.path != keep]
        others.sort(key=lambda e: e.stat().st_mtime, reverse=True)
        for e in others[_KEEP:]:
            shutil.rmtree(e.path, ignore_errors=True)
    except OSError:
        pass


CACHE_DIR = _cache_dir()
if CACHE_DIR is not None:
    numba.config.CACHE_DIR = CACHE_DIR


def njit(fn=None, **kw):
    """numba.njit with on-disk caching keyed by the whole project's sources."""
    opts = {"cache": CACHE_DIR is not None, "nogil": True, "error_model": "numpy"}
    opts.update(kw)
    if fn is None:
        return lambda f: _njit(**opts)(f)
    return _njit(**opts)(fn)


def compiled(kernel, *args):
    """The machine code ``kernel`` runs for arguments of the types of
    ``args``, as a callable that skips numba's dispatch.

    Every call through a numba dispatcher first works out the type of each
    argument to pick the compiled version: ~0.03 us a plain array, ~0.15 us
    a structured record, so a period's kernels with their dozens of
    arguments pay a few microseconds for it at the control rate.  The
    per-period callers (the link's frame kernels, the controller step, the
    plant's period) pass the very same buffers every time, so they look the
    version up once, here (compiling or loading it from the cache as the
    dispatcher would).

    Contract: call the result only with arguments of the same types as
    ``args`` (the same buffers, or ones of the same dtype and shape class):
    the compiled code trusts its signature -- numba's unboxing refuses an
    array of another itemsize or number of dimensions, not one of another
    dtype of the same size or layout, so a caller handed records from
    outside checks their dtype first.  Under ``NUMBA_DISABLE_JIT``, or
    for anything that is not a numba dispatcher, ``kernel`` itself."""
    if numba.config.DISABLE_JIT or not hasattr(kernel, "overloads"):
        return kernel
    sig = tuple(numba.typeof(a) for a in args)
    cres = kernel.overloads.get(sig)
    if cres is None:
        kernel.compile(sig)
        cres = kernel.overloads.get(sig)
    entry = getattr(cres, "entry_point", None)
    return kernel if entry is None else entry
