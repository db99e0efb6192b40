"""Sphinx configuration of the workbench's documentation (``python3 tasks.py docs``).

The site's root is ``docs/``: getting started and the how-tos (reStructuredText), the
design notes ``docs/design/*.md`` (MyST), the example gallery executed at build time
from ``docs/examples/`` into ``docs/gallery/`` (sphinx-gallery; generated, not kept in
git) and the API reference ``docs/api/`` (autosummary into ``docs/api/generated/``).
"""

from pathlib import Path

HERE = Path(__file__).resolve().parent

project = "workbench"
author = "the workbench developers"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.intersphinx",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
autosummary_generate = True
autosummary_imported_members = False
# each object is documented once, where it is defined; the package root's page lists
# the public names (generated below) instead of repeating their documentation
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
exclude_patterns = ["_build", "api/generated/*.tmp", "examples", "api/_inv", "figures"]
html_theme = "alabaster"
html_title = "workbench"
suppress_warnings = ["autosummary.import_cycle"]

# -- links to other projects' documentation (intersphinx) --------------------------
# The build has no internet (CI reaches only the package registries), so each inventory
# is a local file: the real objects.inv of that documentation, with its provenance in
# api/_inv/README.txt; the links go to the real sites. NumPy and CasADi are not mapped:
# no reachable package ships their objects.inv, and a remote fetch would fail the -W
# build (api/_inv/README.txt).
_INV = HERE / "api" / "_inv"
intersphinx_mapping = {
    "python": ("https://docs.python.org/3.11/", str(_INV / "python-3.11.inv")),
    "scipy": ("https://docs.scipy.org/doc/scipy-1.10.1/", str(_INV / "scipy-1.10.1.inv")),
    "control": (
        "https://python-control.readthedocs.io/en/0.10.2/",
        str(_INV / "control-0.10.2.inv"),
    ),
}
intersphinx_timeout = 5

# -- design notes (MyST) -------------------------------------------------------------
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

# -- example gallery (executed at build time) ----------------------------------------
# Each example runs in this process with the environment as set (WORKBENCH_CACHE
# included); the examples write nothing but what sphinx-gallery puts in docs/gallery/
# (figures, notebooks, zips), and no computation-times page is written to docs/.
sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "gallery",
    "filename_pattern": r"/plot_",
    "within_subsection_order": "FileNameSortKey",
    "write_computation_times": False,
    "download_all_examples": False,
    "remove_config_comments": True,
    "matplotlib_animations": False,
    "abort_on_example_error": True,
    "show_memory": False,
    "min_reported_time": 1,
}


def _public_names_page() -> None:
    """Write ``public.rst``: every name of ``workbench.__all__`` linked to its definition."""
    import inspect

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
    target = HERE / "api" / "public.rst"
    if not target.exists() or target.read_text() != text:
        target.write_text(text)


_public_names_page()
