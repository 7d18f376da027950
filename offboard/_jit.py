"""One place that decides how the hot-path math is compiled.

The controller and the physics run thousands of small 3x3/6x6 steps per
simulated second; numpy dispatch (~1 us per call) would dominate, so the
pure-math layers are written once in plain numpy style and compiled with
numba.  ``NUMBA_DISABLE_JIT=1`` runs the very same code as plain Python,
which is what you want in a debugger.
"""
from __future__ import annotations

from numba import njit as _njit


def njit(fn=None, **kw):
    """numba.njit with on-disk caching (compile once per install)."""
    opts = {"cache": True, "nogil": True, "error_model": "numpy"}
    opts.update(kw)
    if fn is None:
        return lambda f: _njit(**opts)(f)
    return _njit(**opts)(fn)
