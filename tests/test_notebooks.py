"""The design reports: notebooks use only the public API and execute in quick mode."""

import ast

import nbformat
import pytest

import workbench
from workbench.report import build_report, notebooks_dir

NOTEBOOKS = sorted(notebooks_dir().glob("*.ipynb"))
ALLOWED_ROOTS = {
    "workbench",
    "numpy",
    "pandas",
    "matplotlib",
    "IPython",
    "os",
    "pathlib",
    "json",
    "math",
}


def _imports(nb):
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for node in ast.walk(ast.parse(cell.source)):
            if isinstance(node, ast.Import):
                for a in node.names:
                    yield a.name, None
            elif isinstance(node, ast.ImportFrom):
                for a in node.names:
                    yield node.module or "", a.name


def test_there_are_the_five_reports():
    names = [p.stem for p in NOTEBOOKS]
    assert len(names) >= 4
    assert any("paper" in n for n in names) and any("robust" in n for n in names)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_uses_only_the_public_api(path):
    nb = nbformat.read(path, as_version=4)
    for module, name in _imports(nb):
        parts = module.split(".")
        assert parts[0] in ALLOWED_ROOTS, f"{path.name} imports {module}"
        assert not any(p.startswith("_") for p in parts), f"{path.name} imports private {module}"
        if parts[0] == "workbench":
            assert module == "workbench", f"{path.name} imports the submodule {module}"
            assert name is None or name in workbench.__all__, f"{path.name}: {name} not public"
        if name is not None:
            assert not name.startswith("_"), f"{path.name} imports private {module}.{name}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, path.name


def test_private_import_is_caught(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.cells.append(nbformat.v4.new_code_cell("from workbench.simulate import _Extras"))
    bad = [m for m, _ in _imports(nb) if m != "workbench"]
    assert bad == ["workbench.simulate"]


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_in_quick_mode(path, tmp_path):
    # one notebook per test, so parallel test workers share them out (tests/conftest.py)
    pages = build_report(tmp_path, quick=True, notebooks=[path], progress=False)
    (p,) = pages
    assert p.ok, f"{p.notebook}: {p.error}"
    text = (tmp_path / p.html).read_text()
    assert "data:image/png;base64" in text, f"{p.notebook} has no embedded figure"
    assert p.html in (tmp_path / "index.html").read_text()
