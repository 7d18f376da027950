"""The layering of SPEC.md, enforced: the flight stack (offboard/) runs with
the harness (sitl/) deleted, the log layer (flight_logs/) imports neither,
and no module imports itself back through others."""
from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("offboard", "sitl", "flight_logs")


def _modules(pkg: str) -> list[str]:
    out = []
    for p in sorted((ROOT / pkg).rglob("*.py")):
        rel = p.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return out


def _loaded_after_importing(pkg: str) -> set[str]:
    code = ("import importlib, sys\n"
            f"for m in {_modules(pkg)!r}:\n"
            "    importlib.import_module(m)\n"
            "print('\\n'.join(sorted(sys.modules)))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    return {m.split(".")[0] for m in r.stdout.split()}


def test_importing_every_flight_stack_module_loads_no_harness_module():
    assert "sitl" not in _loaded_after_importing("offboard")


def _imports(path: pathlib.Path, module: str) -> set[str]:
    """Every module of ours that ``module`` imports, at any depth of its code."""
    tree = ast.parse(path.read_text())
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)   # `from pkg import module`
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _graph() -> dict[str, set[str]]:
    mods = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            rel = p.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = p
    g = {}
    for m, p in mods.items():
        g[m] = {d for d in _imports(p, m) if d in mods and d != m and not m.startswith(d + ".")}
    return g


def test_no_module_imports_itself_back_through_others():
    g = _graph()
    cycles, state, stack = [], {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(g[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_flight_stack_names_no_harness_module_anywhere():
    """Not even lazily: `hexa` finds the harness's commands as entry points."""
    g = _graph()
    bad = {m: sorted(d for d in deps if d.startswith("sitl")) for m, deps in g.items() if m.startswith("offboard")}
    assert not {m: d for m, d in bad.items() if d}
