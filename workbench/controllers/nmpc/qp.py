"""The embedded QP solver of the constrained NMPC kernel: DAQP, built from its published sources.

DAQP (a dual active-set solver for the dense QPs of linear MPC, MIT licence) is not part
of this repository. :func:`sources` takes the C sources from DAQP's source distribution on
PyPI, the version pinned by :data:`DAQP_VERSION` and checked against :data:`DAQP_SHA256`
(the pin is recorded in ``pyproject.toml`` under ``[tool.workbench.embedded-qp]``):

1. the file named by ``$WORKBENCH_DAQP_SDIST``, if set;
2. ``<cache>/sources/daqp-<version>.tar.gz`` (:func:`workbench.integrators.cache.cache_path`);
3. otherwise it is downloaded there by ``python -m pip download --no-deps --no-binary daqp
   daqp==<version>`` (the ordinary client; about a minute, once per cache; ``python3
   tasks.py env`` does it on set-up, so a fresh clone's CI has it before the tests).

A file whose SHA-256 is not the pinned one is refused (and a downloaded one removed). Only
``csrc/src/*.c`` and ``csrc/include/*.h`` are read from the archive (no other member is
extracted or run); :func:`amalgamation` joins them into one translation unit, which the
verified compile cache builds once into a shared library (:func:`load_daqp`, loaded with
``RTLD_GLOBAL`` so that the kernel libraries of :mod:`.constraints` resolve the solver's
functions against it). :func:`header` gives the declarations the kernels compile with.

``WORKBENCH_DAQP_FETCH=0`` forbids the download (then no sources means no constrained
kernel; the NMPC falls back to the CasADi DAQP path).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import re
import subprocess
import sys
import tarfile
import threading
import warnings
from pathlib import Path

from ...integrators import cache as codegen

__all__ = [
    "DAQP_VERSION",
    "DAQP_SHA256",
    "FLAGS",
    "sdist_path",
    "sources",
    "amalgamation",
    "header",
    "load_daqp",
]

DAQP_VERSION = "0.11.0"
"""The DAQP release whose sources are built."""

DAQP_SHA256 = "2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920"
"""SHA-256 of ``daqp-<DAQP_VERSION>.tar.gz`` as published (checked before use)."""

FLAGS = ("-O3",)
"""gcc flags of the DAQP library (DAQP's own build uses -O3)."""

_ORDER = (
    "api.c",
    "avi.c",
    "auxiliary.c",
    "bnb.c",
    "daqp.c",
    "daqp_prox.c",
    "eq_elim.c",
    "factorization.c",
    "hierarchical.c",
    "presolve.c",
    "utils.c",
)
_LOCK = threading.Lock()
_LOADED: dict = {}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 16), b""):
            h.update(block)
    return h.hexdigest()


def sdist_path(fetch: bool | None = None) -> Path | None:
    """The verified DAQP source archive, downloaded into the cache if needed, or None.

    Parameters
    ----------
    fetch : bool, optional
        Whether a missing archive may be downloaded (default: unless
        ``WORKBENCH_DAQP_FETCH=0``).
    """
    name = f"daqp-{DAQP_VERSION}.tar.gz"
    given = os.environ.get("WORKBENCH_DAQP_SDIST")
    if given:
        path = Path(given).expanduser()
        if path.is_file() and _sha256(path) == DAQP_SHA256:
            return path
        warnings.warn(
            f"WORKBENCH_DAQP_SDIST={given} is not the DAQP {DAQP_VERSION} source archive "
            f"(missing, or its SHA-256 is not {DAQP_SHA256}); not using it",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    folder = codegen.cache_path() / "sources"
    path = folder / name
    if path.is_file():
        if _sha256(path) == DAQP_SHA256:
            return path
        warnings.warn(
            f"{path} is not the published DAQP {DAQP_VERSION} archive (SHA-256 mismatch); "
            "removing it and downloading it again",
            RuntimeWarning,
            stacklevel=2,
        )
        path.unlink()
    if fetch is None:
        fetch = os.environ.get("WORKBENCH_DAQP_FETCH", "1") != "0"
    if not fetch:
        return None
    with _LOCK:
        if not path.is_file():
            codegen.cache_dir()
            folder.mkdir(mode=0o700, exist_ok=True)
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps"]
            cmd += ["--no-binary", "daqp", f"daqp=={DAQP_VERSION}", "-d", str(folder)]
            try:
                subprocess.run(cmd, check=True, capture_output=True, timeout=600)
            except (OSError, subprocess.SubprocessError) as err:
                warnings.warn(
                    f"could not download the DAQP {DAQP_VERSION} sources ({' '.join(cmd)}): {err}",
                    RuntimeWarning,
                    stacklevel=2,
                )
                return None
    if not path.is_file():
        return None
    if _sha256(path) != DAQP_SHA256:
        path.unlink()
        warnings.warn(
            f"the downloaded {name} does not have the pinned SHA-256; removed",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return path


@functools.lru_cache(maxsize=4)
def _read(path: str, digest: str) -> tuple[dict, dict]:
    src, inc = {}, {}
    prefix = f"daqp-{DAQP_VERSION}/csrc/"
    with tarfile.open(path, "r:gz") as tar:
        for m in tar.getmembers():
            if not m.isfile() or not m.name.startswith(prefix):
                continue
            rel = m.name[len(prefix) :]
            folder, _, base = rel.partition("/")
            if "/" in base:
                continue
            if folder == "src" and base.endswith(".c"):
                src[base] = tar.extractfile(m).read().decode()
            elif folder == "include" and base.endswith(".h"):
                inc[base] = tar.extractfile(m).read().decode()
    missing = [f for f in _ORDER if f not in src]
    if missing:
        raise RuntimeError(f"the DAQP archive {path} lacks {missing}")
    return src, inc


def sources(fetch: bool | None = None) -> tuple[dict, dict] | None:
    """``(c_files, headers)`` of DAQP (name -> text), or None without the archive."""
    path = sdist_path(fetch)
    if path is None:
        return None
    return _read(str(path), DAQP_SHA256)


def _expand(text: str, headers: dict, seen: set) -> str:
    out = []
    for line in text.splitlines():
        m = re.match(r'\s*#\s*include\s+"([^"]+)"', line)
        if m:
            name = m.group(1)
            if name not in headers:
                raise RuntimeError(f"DAQP source includes {name!r}, not in its include/")
            if name not in seen:
                seen.add(name)
                out.append(_expand(headers[name], headers, seen))
            continue
        out.append(line)
    return "\n".join(out)


def amalgamation(srcs: tuple[dict, dict]) -> str:
    """DAQP's C files as one translation unit (its own headers inlined once)."""
    c_files, headers = srcs
    seen: set = set()
    return "\n".join(_expand(c_files[f], headers, seen) for f in _ORDER) + "\n"


def header(srcs: tuple[dict, dict]) -> str:
    """The declarations of DAQP's API (``api.h`` and ``utils.h`` with what they include,
    inlined)."""
    return _expand('#include "api.h"\n#include "utils.h"', srcs[1], set()) + "\n"


def load_daqp(cache_dir=None, fetch: bool | None = None):
    """The DAQP library (``ctypes.CDLL``, global symbols), or None.

    None when there is no compiler (or ``WORKBENCH_COMPILE=0``), no source archive, or
    the build fails. Loaded once a process.
    """
    if codegen.compiler() is None:
        return None
    srcs = sources(fetch)
    if srcs is None:
        return None
    src = amalgamation(srcs)
    key = (hashlib.sha256(src.encode()).hexdigest(), str(cache_dir))
    lib = _LOADED.get(key)
    if lib is None:
        load = functools.partial(ctypes.CDLL, mode=ctypes.RTLD_GLOBAL)
        lib = codegen.load_library(src, "daqp", load, flags=FLAGS, folder=cache_dir)
        if lib is not None:
            _LOADED[key] = lib
    return lib


def _main(argv=None) -> int:
    """``python -m workbench.controllers.nmpc.qp``: fetch and build DAQP into the cache."""
    lib = load_daqp(fetch=True)
    if lib is None:
        print("DAQP: not available (no compiler, no sources, or the build failed)")
        return 1
    print(f"DAQP {DAQP_VERSION}: built ({sdist_path(False)})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
