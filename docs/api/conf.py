"""Sphinx configuration of the workbench's API reference (``python3 tasks.py docs``)."""

project = "workbench"
author = "the workbench developers"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
]
autosummary_generate = True
autosummary_imported_members = False
# each object is documented once, where it is defined; the package root's page lists
# the public names (generated below) instead of repeating their documentation
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
exclude_patterns = ["_build", "generated/*.tmp"]
html_theme = "alabaster"
html_title = "workbench API reference"
suppress_warnings = ["autosummary.import_cycle"]


def _public_names_page() -> None:
    """Write ``public.rst``: every name of ``workbench.__all__`` linked to its definition."""
    import inspect
    from pathlib import Path

    import workbench

    lines = [
        "Public names",
        "============",
        "",
        "Everything ``import workbench as wb`` offers (``workbench.__all__``), by name, each",
        "linked to the module that defines it.",
        "",
        ".. autosummary::",
        "",
    ]
    for name in sorted(workbench.__all__):
        obj = getattr(workbench, name)
        module = getattr(obj, "__module__", None) if not inspect.ismodule(obj) else None
        if inspect.ismodule(obj):
            lines.append(f"   {obj.__name__}")
        elif module and module.startswith("workbench") and hasattr(obj, "__qualname__"):
            lines.append(f"   {module}.{obj.__qualname__}")
    text = "\n".join(lines) + "\n"
    target = Path(__file__).with_name("public.rst")
    if not target.exists() or target.read_text() != text:
        target.write_text(text)


_public_names_page()
