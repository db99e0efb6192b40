"""Design reports: execute the Jupyter notebooks and publish them as HTML.

:func:`build_report` executes every notebook of ``notebooks/`` with nbclient (in a fresh
kernel of this interpreter), exports each to a self-contained HTML page with its figures
embedded (nbconvert), and writes an ``index.html`` linking them. In quick mode the
notebooks use reduced settings (fewer samples, fewer scenarios); they read it from the
environment variable ``WORKBENCH_REPORT_QUICK``, and put their study outputs under
``WORKBENCH_REPORT_DATA``. Needs the ``notebooks`` extra (``pip install .[notebooks]``).
"""

from __future__ import annotations

import html
import os
import re
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["build_report", "notebooks_dir", "ReportPage"]


def notebooks_dir() -> Path:
    """The ``notebooks/`` folder of the source tree (or of the current directory)."""
    here = Path(__file__).resolve().parents[1] / "notebooks"
    if here.is_dir():
        return here
    return Path.cwd() / "notebooks"


@dataclass(frozen=True)
class ReportPage:
    """One executed notebook."""

    notebook: str
    html: str
    title: str
    seconds: float
    ok: bool
    error: str = ""


def _title(nb) -> str:
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                if line.startswith("#"):
                    return line.lstrip("#").strip()
    return "notebook"


def build_report(
    out: str | os.PathLike,
    *,
    quick: bool = False,
    notebooks=None,
    timeout: int = 3600,
    progress=True,
) -> list[ReportPage]:
    """Execute the notebooks and write HTML pages and an index into ``out``.

    Parameters
    ----------
    out : path
        Output folder (``index.html``, one ``.html`` per notebook, ``data/``).
    quick : bool
        Reduced settings, for tests and CI.
    notebooks : sequence of paths, optional
        Default: every ``*.ipynb`` of :func:`notebooks_dir`, sorted.
    timeout : int
        Seconds allowed per cell.
    progress : bool or callable
        A line as each notebook starts and finishes (with its time): True prints it on
        stderr (the default: a full report runs for minutes), a callable is called with
        each line, False is silent.

    Returns
    -------
    list of ReportPage
        A notebook that raises is reported with ``ok=False`` and its error, and its page
        still shows the cells up to the error.
    """
    try:
        import nbclient  # noqa: F401
        import nbformat
        from nbconvert import HTMLExporter
    except ImportError as err:
        raise RuntimeError(
            f"workbench report needs the notebook extra: pip install -e .[notebooks] ({err})"
        ) from None
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    paths = sorted(notebooks_dir().glob("*.ipynb")) if notebooks is None else list(notebooks)
    if not paths:
        raise FileNotFoundError(f"no notebooks found in {notebooks_dir()}")
    env_before = {
        k: os.environ.get(k)
        for k in ("WORKBENCH_REPORT_QUICK", "WORKBENCH_REPORT_DATA", "MPLBACKEND")
    }
    os.environ["WORKBENCH_REPORT_QUICK"] = "1" if quick else "0"
    os.environ["WORKBENCH_REPORT_DATA"] = str(data)
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    # a kernelspec for this very interpreter, ahead of any user-level "python3" spec
    specs = out / ".kernels"
    _write_kernelspec(specs)
    os.environ["JUPYTER_PATH"] = os.pathsep.join(
        [str(specs), *filter(None, [env_before.get("JUPYTER_PATH")])]
    )
    # the page a reader opens shows text, tables and figures; the code is a second page
    exporter = HTMLExporter(template_name="lab", exclude_input=True, exclude_input_prompt=True)
    code_exporter = HTMLExporter(template_name="lab")
    pages = []
    if progress is True:
        say = _stderr_line
    elif callable(progress):
        say = progress
    else:
        say = lambda line: None  # noqa: E731
    try:
        for n, path in enumerate(paths, 1):
            path = Path(path)
            say(f"[{n}/{len(paths)}] {path.name}: running")
            t0 = time.perf_counter()
            try:
                nb = nbformat.read(path, as_version=4)
            except Exception as err:  # invalid JSON or not a notebook: a failed page
                nb = nbformat.v4.new_notebook()
                nb.cells.append(nbformat.v4.new_markdown_cell(f"# {path.stem}"))
                ok, error = False, f"unreadable notebook: {_plain(str(err)).splitlines()[0]}"
            else:
                ok, error = _execute(nb, out, timeout if not quick else min(timeout, 900))
            body, _ = exporter.from_notebook_node(nb)
            target = out / f"{path.stem}.html"
            target.write_text(body, encoding="utf-8")
            code_body, _ = code_exporter.from_notebook_node(nb)
            (out / f"{path.stem}.code.html").write_text(code_body, encoding="utf-8")
            page = ReportPage(
                path.name, target.name, _title(nb), time.perf_counter() - t0, ok, error
            )
            pages.append(page)
            state = "ok" if ok else f"FAILED ({error})"
            say(f"[{n}/{len(paths)}] {path.name}: {state} in {page.seconds:.1f} s")
    finally:
        for k, v in env_before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    _index(out, pages, quick)
    return pages


def _stderr_line(line: str) -> None:
    print(f"report: {line}", file=sys.stderr, flush=True)


KERNEL_NAME = "workbench-python"

_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def _plain(text: str) -> str:
    """``text`` without terminal colour and cursor codes."""
    return _ANSI.sub("", text)


def _execute(nb, out: Path, timeout: int) -> tuple[bool, str]:
    """Run a notebook in place on a fresh kernel (IPC transport); ``(ok, error)``."""
    from jupyter_client.manager import KernelManager
    from nbclient import NotebookClient

    # IPC sockets need a short path (the Unix limit is about 100 characters)
    sockets = tempfile.mkdtemp(prefix="wb-ipc-")
    km = KernelManager(kernel_name=KERNEL_NAME, transport="ipc", ip=os.path.join(sockets, "k"))
    client = NotebookClient(nb, km=km, timeout=timeout, resources={"metadata": {"path": str(out)}})
    try:
        client.execute()
    except Exception as err:  # cell error, timeout, dead kernel: report, go on
        text = _plain(str(err)).strip()
        return False, f"{type(err).__name__}: {text.splitlines()[-1] if text else ''}"
    finally:
        if km.has_kernel:
            km.shutdown_kernel(now=True)
        shutil.rmtree(sockets, ignore_errors=True)
    return True, ""


def _write_kernelspec(folder: Path) -> None:
    import json
    import sys

    spec = folder / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True, exist_ok=True)
    (spec / "kernel.json").write_text(
        json.dumps(
            {
                "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                "display_name": "Python (workbench)",
                "language": "python",
            }
        )
    )


def _index(out: Path, pages: list[ReportPage], quick: bool) -> None:
    rows = "\n".join(
        f"<li><a href='{html.escape(p.html)}'>{html.escape(p.title)}</a> "
        f"[<a href='{html.escape(p.html[: -len('.html')] + '.code.html')}'>with code</a>] "
        f"<small>({html.escape(p.notebook)}, {p.seconds:.0f} s"
        f"{'' if p.ok else ', FAILED: ' + html.escape(p.error)})</small></li>"
        for p in pages
    )
    mode = "quick settings" if quick else "full settings"
    (out / "index.html").write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>Workbench design reports"
        "</title></head><body style='font-family: sans-serif; max-width: 50em; margin: 2em auto'>"
        "<h1>Folding-boom aerial work platform: design reports</h1>"
        f"<p>Executed with {mode}. Plant load 200 kg (blank in the paper) unless a page says "
        f"otherwise.</p><ol>{rows}</ol></body></html>",
        encoding="utf-8",
    )
