#!/usr/bin/env python3
"""Quick-start driver: sets up a virtual environment and runs the workbench.

Usage::

    python3 tasks.py main      # modal table and the paper reproduction study (out/)
    python3 tasks.py test      # run the whole test suite (with the docstring examples),
                               # one pytest-xdist worker per core (WORKBENCH_TEST_WORKERS)
    python3 tasks.py docs      # build the documentation (Sphinx, warnings are errors) -> out/docs
    python3 tasks.py mutate [module ...]   # mutation testing (tools/mutate.py --list)

Each command creates ``.venv`` next to this file on first use and installs the
workbench (editable, with its test extras) into it. The install is redone only
when ``pyproject.toml`` changes. Only the standard library is used here, so the
script runs on any Python >= 3.11 with pip.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
MARKER = VENV / ".workbench-installed"
EXTRAS = "test,notebooks,docs"


def _parallel(rest: list[str]) -> list[str]:
    """pytest-xdist options for the test run: one worker per core (at most 4), whole files.

    ``WORKBENCH_TEST_WORKERS=N`` sets the count (``0`` or ``1`` runs in one process, as
    does an ``-n``/``-p no:xdist`` of the caller's own). Files stay whole on one worker
    (``--dist loadfile``) so a module's fixtures are built once; the compile cache is
    shared between the workers, which its build locks and atomic renames allow.
    """
    if any(a == "-n" or a.startswith(("-n", "--numprocesses")) or a == "no:xdist" for a in rest):
        return []
    raw = os.environ.get("WORKBENCH_TEST_WORKERS", "")
    try:
        n = int(raw) if raw else min(os.cpu_count() or 1, 4)
    except ValueError:
        sys.exit(f"tasks.py: WORKBENCH_TEST_WORKERS must be a whole number, not {raw!r}")
    if n <= 1:
        return []
    # the files in the order tests/conftest.py gives them (longest first), not by size
    return ["-n", str(n), "--dist", "loadfile", "--no-loadscope-reorder"]


def _venv_python() -> Path:
    if os.name == "nt":
        return VENV / "Scripts" / "python.exe"
    return VENV / "bin" / "python"


def _install_key() -> str:
    text = (ROOT / "pyproject.toml").read_bytes() + EXTRAS.encode()
    return hashlib.sha256(text).hexdigest()


def _pip(py: Path, args: list[str], what: str) -> None:
    """``pip install args`` with a line before and after and pip's own progress.

    pip prints a line per package it collects, builds and installs, and a download bar
    for the large wheels; the lines here say which step runs and how long it took.
    """
    print(f"[tasks] {what} (pip install {' '.join(args)}) ...", flush=True)
    t0 = time.perf_counter()
    subprocess.check_call(
        [str(py), "-m", "pip", "install", "--progress-bar", "on", *args], cwd=ROOT
    )
    print(f"[tasks] {what}: done in {time.perf_counter() - t0:.0f} s", flush=True)


def ensure_env() -> Path:
    """Create the virtual environment and install the package if needed."""
    py = _venv_python()
    has_pip = (
        py.exists()
        and subprocess.call(
            [str(py), "-m", "pip", "--version"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        == 0
    )
    if not has_pip:
        # a missing or broken environment (e.g. created without pip) is made anew
        print(f"[tasks] creating virtual environment in {VENV} (with pip) ...", flush=True)
        t0 = time.perf_counter()
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
        print(f"[tasks] virtual environment created in {time.perf_counter() - t0:.0f} s")
        if MARKER.exists():
            MARKER.unlink()
    key = _install_key()
    if not MARKER.exists() or MARKER.read_text().strip() != key:
        _pip(py, ["--upgrade", "pip"], "upgrading pip")
        _pip(py, ["-e", f".[{EXTRAS}]"], f"installing the workbench and its extras ({EXTRAS})")
        _embedded_qp(py)
        MARKER.write_text(key)
    return py


def _embedded_qp(py: Path) -> None:
    """Fetch DAQP's published sources (the pin in pyproject's [tool.workbench.embedded-qp])
    into the compile cache and build them: the constrained NMPC kernel's QP solver."""
    print("[tasks] building the embedded QP solver (DAQP from its sources) ...", flush=True)
    t0 = time.perf_counter()
    run = "from workbench.controllers.nmpc.qp import _main; raise SystemExit(_main())"
    code = subprocess.call([str(py), "-c", run], cwd=ROOT)
    what = "done" if code == 0 else "FAILED (the constrained NMPC kernel is unavailable)"
    print(f"[tasks] embedded QP solver: {what} in {time.perf_counter() - t0:.0f} s", flush=True)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"main", "test", "docs", "env", "mutate"}:
        print(__doc__)
        return 2
    py = ensure_env()
    cmd, rest = argv[0], argv[1:]
    if cmd == "env":
        return 0
    if cmd == "docs":
        out = rest[0] if rest else "out/docs"
        # the per-module pages and the gallery are generated anew, so a moved module or
        # example leaves no stale page
        for generated in ("api/generated", "gallery"):
            shutil.rmtree(ROOT / "docs" / generated, ignore_errors=True)
        build = [str(py), "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
        return subprocess.call([*build, "docs", out], cwd=ROOT)
    if cmd == "mutate":
        # the mutation extra (mutmut) is installed on first use, not with the test extras
        has = subprocess.call(
            [str(py), "-c", "import mutmut"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        if has != 0:
            _pip(py, ["-e", f".[{EXTRAS},mutation]"], "installing the mutation extra")
        return subprocess.call([str(py), str(ROOT / "tools" / "mutate.py"), *rest], cwd=ROOT)
    if cmd == "main":
        # the main job: modal table, then the paper reproduction study
        rc = subprocess.call([str(py), "-m", "workbench", "modal"], cwd=ROOT)
        if rc:
            return rc
        out = rest or ["--out", "out/paper_reproduction"]
        return subprocess.call([str(py), "-m", "workbench", "study", "paper", *out], cwd=ROOT)
    # pytest's exit code 5 ("no tests ran") is a failure here too.
    rc = subprocess.call([str(py), "-m", "pytest", *_parallel(rest), *rest], cwd=ROOT)
    return 1 if rc == 5 else rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
