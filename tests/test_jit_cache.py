"""Compiled code is never stale: an edit to a kernel in one file reaches the
cached, compiled kernel of another file that calls it (numba's own cache is
keyed per file and would keep running the old code)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# observer.momentum_drift (control/observer.py) inlines geometry.cross
PROBE = ("import numpy as np\n"
         "from offboard.control.observer import momentum_drift\n"
         "from offboard import _jit\n"
         "T = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])\n"
         "print(momentum_drift(np.eye(3), 1.0, T)[4], _jit.CACHE_DIR)\n")


def _run(tree: Path, cache: Path) -> tuple[float, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(tree))
    env.pop("NUMBA_DISABLE_JIT", None)
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=tree, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    value, cache_dir = r.stdout.split()
    return float(value), cache_dir


def test_an_edited_kernel_reaches_the_cached_kernel_of_another_file_that_calls_it(tmp_path):
    tree = tmp_path / "src"
    shutil.copytree(ROOT / "offboard", tree / "offboard", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    v1, dir1 = _run(tree, cache)
    v1_again, dir1_again = _run(tree, cache)         # served from the disk cache
    assert dir1 == dir1_again and any(Path(dir1).rglob("*.nbi"))
    assert v1 == v1_again == -1.0                    # m (v x w)_y for v = x, w = z
    geo = tree / "offboard" / "geometry.py"
    src = geo.read_text()
    old = "out[1] = a[2] * b[0] - a[0] * b[2]"
    assert old in src
    geo.write_text(src.replace(old, "out[1] = 2.0 * (a[2] * b[0] - a[0] * b[2])"))
    v2, dir2 = _run(tree, cache)
    assert v2 == -2.0, "the dependent kernel ran the old, cached code"
    assert dir2 != dir1
