"""The on-disk cache of compiled C libraries.

:func:`compile_library` compiles C source (CasADi-generated code plus a driver) once into
``<cache>/<name>_<hash>.so`` and returns its path; later calls with the same source load it
from the cache. The folder is ``$WORKBENCH_CACHE`` or ``~/.cache/workbench``;
``WORKBENCH_COMPILE=0`` disables compiling (callers then run uncompiled, same results).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

__all__ = ["compile_library", "cache_dir", "compiler", "FLAGS"]

FLAGS = ("-O1",)
"""Compiler flags (-O1: see docs/design/integrators.md)."""

_warned: set[str] = set()


def cache_dir() -> Path:
    """Folder of the compiled libraries."""
    path = Path(os.environ.get("WORKBENCH_CACHE", "~/.cache/workbench")).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler() -> str | None:
    """The C compiler to use (``$CC``, gcc, cc or clang), or None."""
    for c in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if c and shutil.which(c):
            return c
    return None


def _warn(key: str, text: str) -> None:
    if key not in _warned:
        _warned.add(key)
        warnings.warn(text, RuntimeWarning, stacklevel=3)


def compile_library(src: str, name: str, flags=FLAGS, folder=None) -> Path | None:
    """Compile C source into a shared library in the cache; its path, or None.

    The library is ``<cache>/<name>_<hash>.so`` with the hash over the source, the CasADi
    version, the compiler and the flags, so an unchanged source is compiled once and then
    loaded from the cache. The file appears atomically (parallel workers never see a
    partial library). ``folder`` defaults to :func:`cache_dir`. Returns None, with one
    warning, when no compiler is found, compilation fails, or ``WORKBENCH_COMPILE=0``.
    """
    if os.environ.get("WORKBENCH_COMPILE", "1") == "0":
        return None
    cc = compiler()
    if cc is None:
        _warn(
            "nocc",
            "No C compiler found (install gcc or set $CC): running uncompiled CasADi "
            "functions instead, which is slower but gives the same results.",
        )
        return None
    key = hashlib.sha256("|".join([src, ca.__version__, cc, *flags]).encode()).hexdigest()[:20]
    try:
        folder = cache_dir() if folder is None else Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        so = folder / f"{name}_{key}.so"
        if so.exists():
            return so
        fd, c_file = tempfile.mkstemp(suffix=".c", dir=folder)
        os.close(fd)
    except OSError as err:
        _warn(
            "cachefail",
            f"the compile cache folder is not usable ({err}; set $WORKBENCH_CACHE): running "
            "uncompiled CasADi functions instead (slower, same results).",
        )
        return None
    tmp_so = c_file[:-2] + ".so"
    try:
        Path(c_file).write_text(src)
        subprocess.run(
            [cc, *flags, "-fPIC", "-shared", c_file, "-o", tmp_so, "-lm"],
            check=True,
            capture_output=True,
            text=True,
        )
        os.replace(tmp_so, so)  # atomic: parallel workers never see a partial file
    except (OSError, subprocess.CalledProcessError) as err:
        detail = getattr(err, "stderr", None) or str(err)
        _warn(
            "ccfail",
            f"C compilation failed ({detail[:300]}); running uncompiled CasADi functions "
            "instead (slower, same results).",
        )
        return None
    finally:
        for path in (c_file, tmp_so):
            if os.path.exists(path):
                os.remove(path)
    return so
