"""Cheap checks of the documentation's structure (no Sphinx build: ``tasks.py docs``)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _toctree_entries(rst: Path) -> set[str]:
    """The documents listed in the toctrees of ``rst``, relative to the docs root."""
    entries, inside = set(), False
    for line in rst.read_text(encoding="utf-8").splitlines():
        if line.strip().startswith(".. toctree::"):
            inside = True
            continue
        if inside:
            if line.strip() and not line.startswith(" "):
                inside = False
            elif line.strip() and not line.strip().startswith(":"):
                entries.add((rst.parent.relative_to(DOCS) / line.strip()).as_posix())
    return entries


def test_every_design_note_is_in_a_toctree():
    listed = _toctree_entries(DOCS / "design" / "index.rst")
    notes = {p.relative_to(DOCS).with_suffix("").as_posix() for p in DOCS.glob("design/*.md")}
    assert notes, "no design notes found"
    assert notes <= listed, f"design notes in no toctree: {sorted(notes - listed)}"
    assert listed <= notes, f"toctree entries without a file: {sorted(listed - notes)}"


def test_index_links_every_section():
    listed = _toctree_entries(DOCS / "index.rst")
    for page in ("getting_started", "howto/index", "gallery/index", "design/index", "api/index"):
        assert page in listed, f"index.rst does not link {page}"
    for page in _toctree_entries(DOCS / "howto" / "index.rst"):
        assert (DOCS / f"{page}.rst").is_file(), f"how-to {page} has no file"


def test_gallery_examples_exist_and_are_run():
    conf = (DOCS / "conf.py").read_text(encoding="utf-8")
    assert '"examples_dirs": "examples"' in conf and '"gallery_dirs": "gallery"' in conf
    pattern = re.search(r'"filename_pattern": r"([^"]+)"', conf).group(1)
    examples = sorted((DOCS / "examples").glob("*.py"))
    names = {p.stem for p in examples}
    for expected in ("plot_01_first_simulation", "plot_02_margins", "plot_03_lqr_python_control"):
        assert expected in names, f"docs/examples/{expected}.py is missing"
    assert (DOCS / "examples" / "README.txt").is_file()
    for path in examples:
        # each one is executed (matches the pattern) and has a title docstring
        assert re.search(pattern, "/" + path.name), f"{path.name} is not executed by the gallery"
        assert path.read_text(encoding="utf-8").startswith('"""\n'), f"{path.name}: no title"


def test_generated_folders_are_ignored_and_cleaned():
    ignored = (ROOT / ".gitignore").read_text(encoding="utf-8").splitlines()
    tasks = (ROOT / "tasks.py").read_text(encoding="utf-8")
    for folder in ("api/generated", "gallery"):
        assert f"docs/{folder}/" in ignored
        assert f'"{folder}"' in tasks, f"tasks.py docs does not clean docs/{folder}"


def test_intersphinx_inventories_are_local():
    conf = (DOCS / "conf.py").read_text(encoding="utf-8")
    for name in re.findall(r'_INV / "([^"]+)"', conf):
        assert (DOCS / "api" / "_inv" / name).is_file(), f"missing inventory {name}"
