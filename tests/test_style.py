"""The project's style gate: ruff format and lint, and docstrings that stay short and true."""

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "workbench"

# a module docstring is a summary (what the module is, how to use it); derivations and
# measured numbers live in docs/design/*.md
MAX_MODULE_DOCSTRING_LINES = 30
# a tracker number ("issue" and a number, with or without "#"): it rots, the code must
# explain itself
ISSUE_NUMBER = re.compile(r"\bissues?\s*#?\d+", re.IGNORECASE)
CHECKED_FOLDERS = ("workbench", "tests", "benchmarks", "studies", "notebooks")
TEXT_SUFFIXES = {".py", ".md", ".rst", ".txt", ".ipynb", ".toml", ".cfg", ".json", ".yaml"}
SKIPPED_PARTS = {"__pycache__", ".ipynb_checkpoints"}


def _ruff():
    exe = Path(sys.executable).with_name("ruff")
    if exe.exists():
        return str(exe)
    found = shutil.which("ruff")
    if found is None:
        pytest.skip("ruff is not installed (pip install -e .[test])")
    return found


@pytest.mark.parametrize(
    "args", [["check", "."], ["format", "--check", "."]], ids=["lint", "format"]
)
def test_ruff(args):
    proc = subprocess.run([_ruff(), *args], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if not SKIPPED_PARTS & set(p.parts))


def _is_public(path: Path) -> bool:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return not any(part.startswith("_") and part != "__init__" for part in parts)


def _module_docstring(path: Path) -> str | None:
    return ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"), str(path)))


def test_module_docstrings_are_short():
    long = {}
    for path in _modules():
        doc = _module_docstring(path) or ""
        if len(doc.splitlines()) > MAX_MODULE_DOCSTRING_LINES:
            long[str(path.relative_to(ROOT))] = len(doc.splitlines())
    assert not long, (
        f"module docstrings longer than {MAX_MODULE_DOCSTRING_LINES} lines (move the "
        f"derivations and numbers to docs/design/*.md): {long}"
    )


def test_public_modules_have_docstrings():
    public = [p for p in _modules() if _is_public(p)]
    assert len(public) > 20  # the walk found the package
    missing = [str(p.relative_to(ROOT)) for p in public if not (_module_docstring(p) or "").strip()]
    assert not missing, f"public modules without a module docstring: {missing}"


def _checked_files():
    for folder in CHECKED_FOLDERS:
        for path in sorted((ROOT / folder).rglob("*")):
            if (
                path.is_file()
                and path.suffix in TEXT_SUFFIXES
                and not SKIPPED_PARTS & set(path.parts)
            ):
                yield path


def test_no_issue_numbers():
    files = list(_checked_files())
    assert any(p.suffix == ".ipynb" for p in files) and any(p.parent.name == "tests" for p in files)
    found = []
    for path in files:
        text = path.read_text(encoding="utf-8", errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            if ISSUE_NUMBER.search(line):
                found.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()[:80]}")
    assert not found, "issue numbers in the sources:\n" + "\n".join(found)


@pytest.mark.parametrize(
    "text, hit",
    [
        # the word is split here so that this file passes its own check
        ("a baseline (iss" + "ue 5)", True),
        ("see Iss" + "ue #12", True),
        ("iss" + "ues 3 and 4", True),
        ("the issue is the sampling rate", False),
        ("tissue 5", False),
    ],
)
def test_issue_number_pattern(text, hit):
    assert bool(ISSUE_NUMBER.search(text)) is hit
