"""Imports point one way: the layer contracts in pyproject.toml hold and no module cycle exists."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]


def _strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module (or a self-loop)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_planted_cycle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _strongly_connected(edges) == [["a", "b", "c"]]
    assert _strongly_connected({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_the_package():
    # grimp sees every import statement, at module level and inside functions
    graph = grimp.build_graph("workbench", include_external_packages=False)
    edges = {m: set(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    assert _strongly_connected(edges) == []


def test_layer_contracts_hold():
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "importlinter.cli"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "KEPT" in run.stdout


def test_lazy_root_names_are_the_modules_public_names():
    """The names the root loads on first use are exactly those modules' ``__all__``."""
    import importlib

    import workbench as wb

    for module, names in wb._LAZY_NAMES.items():
        mod = importlib.import_module(f"workbench.{module}")
        assert sorted(names) == sorted(mod.__all__), module
        for name in names:
            assert getattr(wb, name) is getattr(mod, name)
            assert name in wb.__all__


def test_importing_the_root_does_not_load_the_analysis_stack():
    """A study worker imports the root: python-control, matplotlib and Optuna wait."""
    import subprocess
    import sys

    code = (
        "import sys, workbench as wb\n"
        "heavy = [m for m in ('control', 'matplotlib', 'optuna', 'workbench.analysis') "
        "if m in sys.modules]\n"
        "print(','.join(heavy))\n"
        "wb.margin_map\n"
        "print('workbench.analysis' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["", "True"]
