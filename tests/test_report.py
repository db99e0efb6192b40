"""Design reports: failing and unreadable notebooks are reported, code is one click away."""

import nbformat

from workbench.report import build_report


def _write(path, *cells):
    nb = nbformat.v4.new_notebook()
    nb.cells = list(cells)
    nbformat.write(nb, path)


def test_report_pages_failures_and_code_pages(tmp_path, capfd):
    src = tmp_path / "nb"
    src.mkdir()
    md, code = nbformat.v4.new_markdown_cell, nbformat.v4.new_code_cell
    _write(src / "a_ok.ipynb", md("# Tiny page"), code("marker_value = 6 * 7\nprint(marker_value)"))
    _write(src / "b_raise.ipynb", md("# Raises"), code("raise ValueError('planted failure')"))
    (src / "c_broken.ipynb").write_text("{not json", encoding="utf-8")
    out = tmp_path / "out"
    pages = build_report(out, notebooks=sorted(src.glob("*.ipynb")))
    assert [p.ok for p in pages] == [True, False, False]
    assert pages[0].title == "Tiny page"
    assert "ValueError: planted failure" in pages[1].error
    assert pages[2].error.startswith("unreadable notebook")
    for p in pages:
        assert "\x1b" not in p.error
    # the reader's page shows the output, not the code; the code page shows both
    page = (out / "a_ok.html").read_text()
    with_code = (out / "a_ok.code.html").read_text()
    assert "42" in page and "marker_value" not in page
    assert "marker_value" in with_code
    index = (out / "index.html").read_text()
    for name in ("a_ok.html", "b_raise.html", "c_broken.html", "a_ok.code.html"):
        assert name in index
    assert index.count("FAILED") == 2
    # the kernels run over IPC and are shut down cleanly: nothing printed about them
    err = capfd.readouterr().err
    assert "WARNING" not in err and "Traceback" not in err
    # a line per notebook started and finished, with its time, on stderr
    assert "report: [1/3] a_ok.ipynb: running" in err
    assert "report: [1/3] a_ok.ipynb: ok in " in err
    line = next(
        x for x in err.splitlines() if x.startswith("report: [2/3] b_raise.ipynb: FAILED (")
    )
    assert "ValueError: planted failure" in line
    assert "report: [3/3] c_broken.ipynb: FAILED (unreadable notebook" in err
